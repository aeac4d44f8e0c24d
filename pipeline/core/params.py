"""The five TSV-BRDF parameters of the paper's Eq. 1, in a fixed order.

``Kd.R Kd.G Kd.B`` are the diffuse albedo (linear Rec.709, white-standard
normalized, so a white Lambertian standard reads 1), ``Ks`` the specular
intensity (HDR, up to ~30) and ``sigma`` the Gaussian lobe width in radians.
"""

PARAMETER_NAMES: tuple[str, ...] = ("Kd.R", "Kd.G", "Kd.B", "Ks", "sigma")
N_PARAMETERS = len(PARAMETER_NAMES)

#: Parameters that are colour (share a colour space); the others are raw data.
COLOR_PARAMETERS: tuple[str, ...] = ("Kd.R", "Kd.G", "Kd.B")

#: Parameter indices by the groups a renderer sees: Kd (RGB), Ks, sigma.
PARAMETER_GROUPS: dict[str, tuple[int, ...]] = {"Kd": (0, 1, 2), "Ks": (3,), "sigma": (4,)}

#: Physically meaningful lower bound of each parameter (inclusive unless the
#: parameter must be strictly positive). Values below are invalid input.
STRICTLY_POSITIVE: frozenset[str] = frozenset({"sigma"})


#: The smallest value each parameter may take where the model is evaluated (renderers,
#: ``staf eval``): Kd and Ks >= 0, sigma >= 1e-4 rad (the BSDFs' floor). An
#: extrapolated time, or texels whose fit dips below, are clamped here.
PARAMETER_MINIMUM: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 1e-4)


def clamp_parameters(values):
    """``(values clamped to PARAMETER_MINIMUM, texels clamped per parameter)``.

    ``values``: ``(..., 5)`` parameters; the counts are a ``(5,)`` int array.
    """
    # Here, not at the top: the command line's parser reads the names (its fit options'
    # defaults), and ``staf --help`` must not wait for numpy.
    import numpy as np

    low = np.asarray(PARAMETER_MINIMUM, dtype=values.dtype)
    below = values < low
    counts = below.reshape(-1, len(PARAMETER_NAMES)).sum(axis=0)
    return np.where(below, low, values), counts


def parameter_index(name: str) -> int:
    """Index of parameter ``name`` in :data:`PARAMETER_NAMES`."""
    try:
        return PARAMETER_NAMES.index(name)
    except ValueError:
        raise KeyError(
            f"unknown TSV-BRDF parameter {name!r}; expected one of {', '.join(PARAMETER_NAMES)}"
        ) from None
