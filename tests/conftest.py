"""Shared fixtures: synthetic samples are deterministic, so they are cached per session."""

import functools

import pytest

from pipeline.core.synthetic import synthesize


@functools.cache
def _sample(process, size, frames, noise, seed):
    return synthesize(process, (size, size), frames, noise=noise, seed=seed)


@pytest.fixture(scope="session")
def sample():
    """``sample(process, size=48, frames=30, noise=0.01, seed=0)`` -> SyntheticSample."""

    def make(process="drying", size=48, frames=30, noise=0.01, seed=0):
        return _sample(process, size, frames, noise, seed)

    return make
