"""Fixtures shared by the capture tests."""

import pytest

from pipeline.capture.sim_controller import SimulatedDomeController


@pytest.fixture
def sim():
    """The simulated dome controller on its pseudo-terminal; closed after the test, which
    fails if the simulator recorded an error or its thread outlived the close."""
    device = SimulatedDomeController()
    yield device
    device.close()
    assert device.error is None
    assert not device._thread.is_alive()
