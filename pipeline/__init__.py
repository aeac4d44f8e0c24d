"""Time-varying materials pipeline: capture, STAF fitting, publishing.

Stages live in sub-packages (``capture``, ``fit``, ``publish``, ...); the
in-memory types they exchange live in :mod:`pipeline.core`.
"""

__version__ = "0.1.0"
