"""The paper's experiments, reproduced with legjax: `python -m experiments.reproduce` (see README.md)."""
