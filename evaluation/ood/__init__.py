"""The out-of-distribution test set of perception: frames drawn by a rendering path of their
own (PyBullet directly, not the simulator's scene building or look), never used for training,
tuning or model selection.

- :mod:`evaluation.ood.layout`: seeded layouts and their labels (no rendering);
- :mod:`evaluation.ood.render`: the frames of a layout;
- :mod:`evaluation.ood.run`: the set through the perception pipeline, strictly scored.

``swarmvlm perception-eval --set ood`` runs it; docs/PERCEPTION.md has the figures.
"""
