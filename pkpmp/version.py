"""The version of pkpmp (recorded in checkpoints and results; ``pkpmp.__version__``)."""

__version__ = "0.1.0"
