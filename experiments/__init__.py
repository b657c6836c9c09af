"""One entry point per result of the paper (``python -m experiments.<name> [--quick]``); see
experiments/README.md. Shared machinery: ``experiments.common``."""
