"""The batched per-pixel Eq. 6 solver against known answers."""

import numpy as np
import pytest

from pipeline.core.eq6 import solve_eq6
from pipeline.core.phi import PhiCurve


def sigmoid_phi():
    return PhiCurve.from_function(lambda s: 1 / (1 + np.exp(-(s - 0.5) / 0.1)), (-0.6, 1.8), 512)


def rust_phi():
    return PhiCurve.from_function(lambda s: 2.4 * s - 3.15 * s**2 + s**3, (-0.3, 2.0), 512)


def pixels(phi, t, A, D, R, O):
    return (A[:, None] * phi(R[:, None] * t[None, :] - O[:, None]) + D[:, None]).astype(
        np.float32)


@pytest.mark.parametrize("make_phi", [sigmoid_phi, rust_phi])
def test_recovers_factors_of_noise_free_pixels(make_phi):
    phi = make_phi()
    rng = np.random.default_rng(1)
    n = 500
    t = np.linspace(0, 1, 30)
    A = rng.uniform(0.5, 2.0, n) * rng.choice([-1, 1], n)
    D = rng.uniform(-0.5, 0.5, n)
    R = np.exp(rng.uniform(-0.5, 0.5, n))
    O = rng.uniform(-0.2, 0.2, n)
    p = pixels(phi, t, A, D, R, O)
    res = solve_eq6(t, p, np.ones_like(p), phi)
    fit = pixels(phi, t, res.A, res.D, res.R, res.O)
    # float32 data: residuals at the float32 rounding level of values ~O(1).
    assert np.sqrt(np.mean((fit - p) ** 2)) < 1e-5
    np.testing.assert_allclose(res.R, R, rtol=2e-3)
    np.testing.assert_allclose(res.O, O, atol=2e-3)


def test_global_start_avoids_the_wrong_side_of_a_bump():
    """Started at R = 1, O = 0 alone, pixels past the bump of a rust curve get trapped."""
    phi = rust_phi()
    t = np.linspace(0, 1, 30)
    n = 400
    rng = np.random.default_rng(2)
    R = rng.uniform(0.5, 0.9, n)
    O = rng.uniform(-1.1, -0.9, n)  # effective time ~[1.0, 1.9]: past the bump
    A = np.ones(n)
    D = np.zeros(n)
    p = pixels(phi, t, A, D, R, O)
    w = np.ones_like(p)
    good = solve_eq6(t, p, w, phi)
    naive = solve_eq6(t, p, w, phi, grid=0)
    rms = lambda r: np.sqrt(r.cost / r.n_obs)  # noqa: E731
    assert np.percentile(rms(good), 99) < 1e-4
    assert np.mean(rms(naive) > 1e-3) > 0.2


def test_weights_exclude_observations_and_nan_is_ignored():
    phi = sigmoid_phi()
    t = np.linspace(0, 1, 20)
    p = pixels(phi, t, np.array([1.0]), np.array([0.2]), np.array([1.1]), np.array([0.05]))
    w = np.ones_like(p)
    p[0, 3] = np.nan
    p[0, 7] = 1e6
    w[0, [3, 7]] = 0
    res = solve_eq6(t, p, w, phi)
    assert res.n_obs[0] == 18
    assert res.R[0] == pytest.approx(1.1, rel=1e-3)
    assert np.isfinite([res.A[0], res.D[0], res.R[0], res.O[0]]).all()


def test_constant_pixel_has_undetermined_rate_and_offset():
    phi = sigmoid_phi()
    t = np.linspace(0, 1, 20)
    p = np.full((1, 20), 0.4, np.float32)
    res = solve_eq6(t, p, np.ones_like(p), phi)
    assert res.cost[0] < 1e-10
    assert np.isfinite([res.A[0], res.D[0], res.R[0], res.O[0]]).all()
    assert np.isinf(res.var_logR[0]) or res.var_logR[0] * 1e-12 > 1e-3 or abs(res.A[0]) < 1e-6


def test_pixel_without_observations():
    phi = sigmoid_phi()
    t = np.linspace(0, 1, 5)
    p = np.full((2, 5), np.nan, np.float32)
    res = solve_eq6(t, p, np.zeros_like(p), phi)
    assert res.n_obs.tolist() == [0, 0]
    assert np.isinf(res.var_O).all()


def test_warm_starts_alone_converge_from_near_the_answer():
    """No grid, one warm start near the answer (a coherence re-solve): three iterations at
    a loose tolerance land where twenty at the default do, to well within the noise."""
    phi = sigmoid_phi()
    rng = np.random.default_rng(3)
    n = 300
    t = np.linspace(0, 1, 30)
    A, D = rng.uniform(0.5, 2.0, n), rng.uniform(-0.5, 0.5, n)
    R, O = np.exp(rng.uniform(-0.5, 0.5, n)), rng.uniform(-0.2, 0.2, n)
    p = pixels(phi, t, A, D, R, O) + rng.normal(0, 0.01, (n, t.size)).astype(np.float32)
    w = np.ones_like(p)
    start = [(R * np.exp(rng.normal(0, 0.05, n)), O + rng.normal(0, 0.02, n))]
    full = solve_eq6(t, p, w, phi, grid=0, init=start)
    quick = solve_eq6(t, p, w, phi, grid=0, init=start, max_iter=3, rel_tol=1e-4)
    noise_var = 0.01**2
    assert np.all(quick.cost >= full.cost - 1e-9 * noise_var * t.size)
    assert np.percentile(quick.cost - full.cost, 99) < 0.05 * noise_var
    assert np.all(np.isfinite(quick.var_logR)) and np.all(np.isfinite(quick.var_O))


def noisy_rust_pixels(seed: int, n: int):
    """``(phi, t, values, weights)``: ``n`` pixels of the rust curve over 30 frames with
    spread factors, 1% noise and 5% of the frames missing (full and partial rows both)."""
    phi = rust_phi()
    rng = np.random.default_rng(seed)
    t = np.linspace(0, 1, 30)
    p = pixels(phi, t, rng.uniform(0.5, 2.0, n), rng.uniform(-0.5, 0.5, n),
               np.exp(rng.uniform(-1, 1, n)), rng.uniform(-0.3, 0.3, n))
    p += rng.normal(0, 0.01, p.shape).astype(np.float32)
    return phi, t, p, (rng.random(p.shape) > 0.05).astype(np.float32)


def test_the_result_does_not_depend_on_how_the_pixels_are_split_over_threads(monkeypatch):
    """The compiled kernels' threads claim chunks of pixels: whatever the chunks, each
    pixel's solution is the same, bit for bit (strict IEEE, one pixel's sums in one
    thread in frame order)."""
    from pipeline.core import kernels

    phi, t, p, w = noisy_rust_pixels(7, 3000)
    whole = solve_eq6(t, p, w, phi)
    monkeypatch.setattr(kernels, "CHUNK_PIXELS", 29)
    split = solve_eq6(t, p, w, phi)
    for field in ("A", "D", "R", "O", "cost", "var_logR", "var_O"):
        np.testing.assert_array_equal(getattr(split, field), getattr(whole, field), field)


def test_the_generic_build_of_the_kernels_gives_the_avx2_builds_results(monkeypatch, tmp_path):
    """The kernels are compiled for AVX2 and for generic x86-64 and picked at load time;
    both do the same IEEE operations lane by lane, so a machine without AVX2 fits the same
    maps: the library built without the AVX2 clones (as the generic build runs) solves
    the same pixels bit for bit, full and partial rows, through the screen and the
    passes."""
    import ctypes
    import re
    import shutil
    import subprocess
    from pathlib import Path

    from pipeline.core import kernels

    if shutil.which("gcc") is None:
        pytest.skip("gcc is a build requirement of the package; not on this machine")
    sources = Path(kernels.__file__).parent
    generic = tmp_path / "_eq6.c"
    generic.write_text(re.sub(r'__attribute__\(\(target_clones\([^)]*\)\)\)', "",
                              (sources / "_eq6.c").read_text()))
    library = tmp_path / "generic.so"
    subprocess.run(["gcc", "-O3", "-shared", "-fPIC", "-ffp-contract=off", "-fno-fast-math",
                    "-Wno-psabi", "-o", str(library), str(generic), str(sources / "_grid.c"),
                    "-lm"], check=True)
    phi, t, p, w = noisy_rust_pixels(11, 2000)
    dispatched = solve_eq6(t, p, w, phi)
    lib = ctypes.CDLL(str(library))
    for name, (restype, argtypes) in kernels._SIGNATURES.items():
        getattr(lib, name).restype = restype
        getattr(lib, name).argtypes = argtypes
    monkeypatch.setitem(kernels.loaded(), "lib", lib)
    plain = solve_eq6(t, p, w, phi)
    for field in ("A", "D", "R", "O", "cost", "var_logR", "var_O"):
        np.testing.assert_array_equal(getattr(plain, field), getattr(dispatched, field), field)


def test_kernels_not_built_is_a_clear_error(monkeypatch):
    """A checkout whose compiled kernels were never built says how to build them."""
    import sys

    from pipeline.core import kernels
    from pipeline.core.errors import StafError

    monkeypatch.setattr(kernels, "_LOADED", {})
    import pipeline.core

    monkeypatch.setitem(sys.modules, "pipeline.core._kernels", None)  # the import fails
    monkeypatch.delattr(pipeline.core, "_kernels", raising=False)
    with pytest.raises(StafError, match="not built: run `make setup`"):
        solve_eq6(np.linspace(0, 1, 4), np.zeros((1, 4)), np.ones((1, 4)), rust_phi())


@pytest.mark.filterwarnings("ignore:This process .* is multi-threaded:DeprecationWarning")
def test_a_forked_child_runs_the_kernels_on_its_own_threads():
    """The kernels' thread pool does not survive a fork: a child process loads the
    library afresh and solves, rather than waiting on threads it does not have."""
    import multiprocessing

    phi = rust_phi()
    t = np.linspace(0, 1, 12)
    p = pixels(phi, t, np.ones(300), np.zeros(300), np.ones(300), np.zeros(300))
    parent = solve_eq6(t, p, np.ones_like(p), phi)  # loads the kernels and starts the pool
    with multiprocessing.get_context("fork").Pool(1) as pool:
        child = pool.apply_async(solve_eq6, (t, p, np.ones_like(p), phi)).get(timeout=60)
    np.testing.assert_array_equal(child.R, parent.R)
