"""The knobs of the STAF fit (:class:`FitOptions`), apart from the fit itself so that
reading them (the command line's defaults) loads none of its compiled kernels."""

from __future__ import annotations

from dataclasses import dataclass

from ..core.errors import InputError
from ..core.params import PARAMETER_NAMES


@dataclass
class FitOptions:
    """Knobs of the STAF fit; every one has a default that works.

    Attributes
    ----------
    subset_size
        Pixels in the random subset the iteration runs on (paper: 400).
    iterations
        Two-step iterations on the subset (paper: 5).
    max_iterations
        Further iterations are run, up to this many in all, while each still
        lowers the subset RMS by more than ``convergence`` (relative): five
        are not enough when stiff and ordinary pixels mix.
    convergence
        Relative RMS decrease below which the iteration has converged.
    solver_iterations
        Levenberg-Marquardt iterations per pixel in Eq. 6.
    grid
        Points per side of the candidate effective-interval grid that gives
        every pixel a global start (``grid*(grid-1)/2`` starts).
    starts
        Levenberg-Marquardt runs per pixel from the best grid candidates; a
        run whose residual is consistent with the noise ends the search.
    amplitude_bound
        A pixel's change over the whole of J, ``|A| (max phi - min phi)``, may
        be at most this multiple of the range of all observations of the
        parameter (0.1 to 99.9 percentile).
    bandwidth
        Gasser-Mueller kernel bandwidth in normalized time; default the
        median frame spacing.
    phi_samples
        Samples of the stored phi curve over J.
    phi_segments
        B-spline knot intervals of the final smooth phi.
    rate_tolerance
        Largest standard error of log R for R to count as identifiable.
    offset_tolerance
        Largest standard error of O, as a fraction of the length of J.
    significance
        A pixel changes significantly when the model explains more than this
        many noise variances beyond a constant.
    negative_tolerance
        Values below ``-negative_tolerance * scale`` (scale: the parameter's
        99th percentile magnitude) are impossible and excluded.
    seed
        Seed of the subset selection.
    parameters
        Names of the parameters to fit; the others get a flat model.
    chunk_pixels
        Pixels per call of the Eq. 6 kernel (bounds its scratch memory).
    tile_pixels
        Pixels per band of whole rows, the unit of work (a task on a
        cluster) and of memory: a band's observations are all a task holds.
        The result does not depend on it.
    coherence
        Passes of the spatial-coherence step (:mod:`pipeline.fit.coherence`)
        after the full-resolution solve; 0 leaves every pixel's own solution.
    coherence_weight
        The prior's weight, in noise variances per scale of deviation from
        the neighbours.
    coherence_rate_scale, coherence_offset_scale
        The scales: of log R, and of O as a fraction of the length of J.
    coherence_rms_budget
        How much the coherence step may raise a parameter's RMS residual
        (relative), at least: coherent solutions that fit no worse are always
        taken, the others in order of their cost while the total stays within
        it, or within what the noise alone costs a pixel whose rate and offset
        its neighbours give where that is more (``sqrt((F - 2) / (F - 4)) - 1``
        with F frames: 0.09 at 15, 0.15 at 10, 0.41 at 6;
        :func:`pipeline.fit.staf_fit.coherence_budget`).
    """

    subset_size: int = 400
    iterations: int = 5
    max_iterations: int = 20
    convergence: float = 0.005
    solver_iterations: int = 20
    grid: int = 16
    starts: int = 3
    amplitude_bound: float = 3.0
    bandwidth: float | None = None
    phi_samples: int = 256
    phi_segments: int = 128
    rate_tolerance: float = 0.1
    offset_tolerance: float = 0.05
    significance: float = 25.0
    negative_tolerance: float = 0.05
    seed: int = 0
    parameters: tuple[str, ...] = PARAMETER_NAMES
    chunk_pixels: int = 32768
    tile_pixels: int = 262144
    coherence: int = 3
    coherence_weight: float = 4.0
    coherence_rate_scale: float = 0.1
    coherence_offset_scale: float = 0.02
    coherence_rms_budget: float = 0.045

    def __post_init__(self) -> None:
        positive_ints = ("subset_size", "solver_iterations", "phi_samples", "phi_segments",
                         "chunk_pixels", "tile_pixels")
        for name in positive_ints:
            if int(getattr(self, name)) < 1:
                raise InputError(f"fit option {name} must be >= 1, got {getattr(self, name)}")
        if self.iterations < 0:
            raise InputError(f"fit option iterations must be >= 0, got {self.iterations}")
        if self.coherence < 0:
            raise InputError(f"fit option coherence must be >= 0, got {self.coherence}")
        for name in ("coherence_weight", "coherence_rate_scale", "coherence_offset_scale",
                     "coherence_rms_budget"):
            if not getattr(self, name) > 0:
                raise InputError(f"fit option {name} must be positive")
        if self.phi_samples < 2:
            raise InputError("fit option phi_samples must be >= 2")
        if self.bandwidth is not None and not self.bandwidth > 0:
            raise InputError(f"fit option bandwidth must be positive, got {self.bandwidth}")
        for name in ("rate_tolerance", "offset_tolerance", "significance"):
            if not getattr(self, name) > 0:
                raise InputError(f"fit option {name} must be positive")
        unknown = [p for p in self.parameters if p not in PARAMETER_NAMES]
        if unknown:
            raise InputError(f"fit option parameters: unknown {', '.join(unknown)}")
        self.parameters = tuple(self.parameters)
