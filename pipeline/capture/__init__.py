"""Capture stage: the light/camera dome and its serial controller (paper section 4.1).

Modules
-------
``protocol``
    The framed binary protocol spoken on the controller's serial line
    (see ``docs/controller-protocol.md``); pure, no I/O.
``controller``
    The ``Controller`` interface and ``SerialController``, the driver that
    speaks the protocol over pyserial.
``sim_controller``
    ``SimulatedDomeController``: a simulated controller on a pseudo-terminal,
    with fault injection, for tests and ``--sim`` sessions.
``dome``, ``camera``, ``hdr``
    Dome geometry; the ``Camera`` interface and the simulated camera; the
    cameras' response and the HDR merge of exposures. (The white standard's
    normalization is the BRDF fit's, in texel space: ``pipeline.fit.brdf_fit``.)
``board``, ``calibration``
    The ChArUco board; spot and corner detection, bundle adjustment,
    mirror-ball LED location, and ``calibrate_capture`` (``staf calibrate``).
``session``, ``clock``, ``run``
    The time-lapse ``CaptureSession``, its clocks, and ``run_capture``
    (``staf capture``).
``sim_dome``
    ``SimulatedDome``: the physical world of a simulated session.

Import the submodules directly; this package imports nothing heavy.
"""
