"""The detector's data and training: frames rendered by the simulator and labelled from the
layout (``data``), the training loop and held-out scoring (``train``), and the
``train-detector`` and ``perception-eval`` commands (``cli``).

    swarmvlm train-detector --frames 4800 --epochs 10   # render, train, write weights
    swarmvlm perception-eval --frames-per-lighting 300  # case accuracy on unseen seeds

The network itself and its loading stay with the service (``services.vlm_rag.detector.model``).
"""
