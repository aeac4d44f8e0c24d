import numpy as np
import pytest

from pipeline.core.errors import InputError
from pipeline.core.synthetic import PROCESSES, make_truth, synthesize


@pytest.mark.parametrize("process", PROCESSES)
def test_truth_is_in_the_paper_gauge_and_physical(process):
    s = synthesize(process, (24, 20), 12, noise=0.0, seed=3)
    m = s.truth
    for k in range(5):
        assert m.A[..., k].mean() == pytest.approx(1.0, abs=1e-5)
        assert m.D[..., k].mean() == pytest.approx(0.0, abs=1e-5)
        assert m.R[..., k].mean() == pytest.approx(1.0, abs=1e-5)
        assert m.O[..., k].mean() == pytest.approx(0.0, abs=1e-5)
    assert np.all(s.clean[..., :4] >= 0), "Kd and Ks must not go negative"
    assert np.all(s.clean[..., 4] > 0), "sigma must stay positive"
    assert s.clean[..., 3].max() <= 31.0


def test_deterministic_and_seeded():
    a = synthesize("rusting", (16, 16), 5, seed=7)
    b = synthesize("rusting", (16, 16), 5, seed=7)
    c = synthesize("rusting", (16, 16), 5, seed=8)
    np.testing.assert_array_equal(a.tsv.values, b.tsv.values)
    assert not np.array_equal(a.tsv.values, c.tsv.values)


def test_noise_level_is_what_was_asked():
    s = synthesize("drying", (64, 64), 20, noise=0.01)
    residual = (s.tsv.values - s.clean).reshape(-1, 5)
    peak = np.abs(s.clean).reshape(-1, 5).max(axis=0)
    np.testing.assert_allclose(residual.std(axis=0), 0.01 * peak, rtol=0.03)


def test_rust_red_is_non_monotonic_and_decay_specular_is_hdr():
    rust = make_truth("rusting", (8, 8))
    d = np.diff(rust.phi[0].samples)
    assert (d > 0).any() and (d < 0).any()
    decay = synthesize("decay", (32, 32), 10, noise=0.0)
    assert decay.clean[..., 3].max() > 20


def test_unknown_process_is_refused():
    with pytest.raises(InputError, match="unknown process"):
        make_truth("melting")


def test_the_streamed_sample_is_the_in_memory_sample_byte_for_byte(tmp_path):
    """write_synthetic_tsv (staf synth) holds one frame: same folder as synthesize()."""
    import tracemalloc

    from pipeline.core.synthetic import synthesize, write_synthetic_tsv

    synthesize("rusting", (40, 32), 9, noise=0.02, seed=4).tsv.write(tmp_path / "memory")
    truth = write_synthetic_tsv(tmp_path / "streamed", "rusting", (40, 32), 9, noise=0.02,
                                seed=4)
    files = sorted(p.relative_to(tmp_path / "memory") for p in (tmp_path / "memory").rglob("*")
                   if p.is_file())
    assert len(files) == 9 + 2
    for name in files:
        assert (tmp_path / "streamed" / name).read_bytes() == \
            (tmp_path / "memory" / name).read_bytes(), name
    assert truth.time.n_frames == 9

    def peak(frames):
        tracemalloc.start()
        write_synthetic_tsv(tmp_path / f"f{frames}", "drying", (256, 256), frames)
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        return peak

    # Memory does not grow with the frames (the truth's maps and one frame are held);
    # 60 frames of 256x256 are 79 MB of float32 values alone.
    few, many = peak(6), peak(60)
    assert many < 1.1 * few
    assert many < 0.6 * 256 * 256 * 60 * 5 * 4
