"""The project's own obstacle detector: a small CNN (``model``: the network, its input
preparation, decoding and loading). The backend that serves it is
:mod:`services.vlm_rag.backends.detector`; its weights and model card live in
``services/vlm_rag/weights/``; its training data and training loop live in ``evaluation.detector``.
"""
