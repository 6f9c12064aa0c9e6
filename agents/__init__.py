"""agents: the learner. A MultiXNet-style joint detection + prediction network trained with
the ellipse loss of Cui et al. (ICRA 2021), its baselines, metrics and the paper's tables."""

__version__ = "0.1.0"
