"""The project's own obstacle detector: a small CNN trained on frames rendered by ``sim/``.

    swarmvlm train-detector --frames 4800 --epochs 10   # render, train, write weights
    swarmvlm perception-eval --frames-per-lighting 300  # case accuracy on unseen seeds

``model`` holds the network and its decoding, ``data`` the rendered, labelled frames, ``train``
the training loop and held-out scoring, ``cli`` the two entry points. The backend that serves
it is :mod:`services.vlm_rag.backends.detector`; its weights and model card live in
``services/vlm_rag/weights/``.
"""
