"""U-STAR-PIML training path: data generation, model, staged training, evaluation, export."""

__version__ = "0.1.0"
