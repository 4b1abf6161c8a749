"""cleanmap_train: train, distil and evaluate the CleanMAP lane-visibility scorer.

A library: importing it prints nothing, parses no arguments and touches no files. The
``cleanmap`` command lives in :mod:`cleanmap_train.cli`.
"""

__version__ = "0.1.0"
