"""Exact L2 search over the stored descriptions with FAISS ``IndexFlatL2``, as in the paper.

    index = CaseIndex.build(db, embedder)
    index.search(vector, k=8)      # [(case_id, l2_distance), ...], nearest first

FAISS's flat L2 index returns *squared* distances; :meth:`CaseIndex.search` returns the L2
distance itself. An index is immutable: a change to the case database builds a new one, and
the service swaps the reference, so a request in flight finishes on the index it started with.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from services.vlm_rag.cases import CaseDatabase
from services.vlm_rag.embedder import DIMENSIONS, Embedder

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class CaseIndex:
    db: CaseDatabase
    # the case of each row of the index
    row_case: tuple[str, ...]
    # the description of each row
    row_text: tuple[str, ...]
    faiss_index: Any

    @classmethod
    def build(cls, db: CaseDatabase, embedder: Embedder) -> CaseIndex:
        import faiss

        entries = db.entries()
        vectors = embedder.encode([text for _, text in entries])
        index = faiss.IndexFlatL2(DIMENSIONS)
        index.add(np.ascontiguousarray(vectors, dtype=np.float32))
        logger.info("index built: %d descriptions of %d cases", index.ntotal, len(db.cases))
        return cls(
            db=db,
            row_case=tuple(cid for cid, _ in entries),
            row_text=tuple(text for _, text in entries),
            faiss_index=index,
        )

    @property
    def size(self) -> int:
        return int(self.faiss_index.ntotal)

    def search(self, vector: NDArray[np.float32], k: int = 8) -> list[tuple[str, float]]:
        """The ``k`` nearest stored descriptions as ``(case_id, L2 distance)``, nearest first."""
        query = np.ascontiguousarray(np.asarray(vector, dtype=np.float32).reshape(1, DIMENSIONS))
        sq, rows = self.faiss_index.search(query, min(k, self.size))
        return [
            (self.row_case[r], float(np.sqrt(max(float(d), 0.0))))
            for d, r in zip(sq[0], rows[0], strict=True)
            if r >= 0
        ]
