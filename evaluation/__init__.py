"""Evaluation: whatever needs both the simulator and the perception service.

``trials`` runs seeded trials (in parallel), ``tune`` searches parameter sets on the design
range, ``report`` writes the results page and its figures, ``stats`` holds the intervals and
paired tests, ``cli`` the ``eval``/``tune``/``report`` commands, and ``detector`` the detector's
rendered training data, its training loop and its scoring.
"""
