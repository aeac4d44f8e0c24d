"""The names of the synthetic sample families (:mod:`pipeline.core.synthetic`).

Apart from the simulator so that the command line's ``--process`` / ``--sim`` choices
load no numpy (``staf --help`` stays fast); :mod:`pipeline.core.synthetic` re-exports
them.
"""

PROCESSES: tuple[str, ...] = ("drying", "decay", "rusting", "charring")
