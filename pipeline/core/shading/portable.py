"""The portable network: a STAF material from MaterialX standard-library nodes only.

What a renderer with none of this project's files sees by default (the ``portable``
variant of a published material's ``stafNetwork``): no custom nodedef, no GLSL,
nothing to put on a search path.

- **The factor maps** A, D, R, O are ordinary ``image`` nodes at the geometry's
  texture coordinate (mip-mapped by the renderer as any texture: their levels are
  fitted, :mod:`pipeline.core.downsample`).
- **phi** is evaluated from its breakpoints with math nodes: ``t' = R t - O``,
  ``s = clamp((t' - j_min) / (j_max - j_min), 0, 1)``, then the piecewise-linear
  curve through the breakpoints (:meth:`pipeline.core.phi.PhiCurve.breakpoints`,
  within :data:`CURVE_TOLERANCE` of the curve's range) as
  ``phi_0 + sum_k slope_k clamp(s - s_k, 0, s_{k+1} - s_k)``, four segments per
  ``vector4`` subtract, clamp and dot product. No texture coordinate depends on
  data, so nothing is sampled with a mip level chosen from the derivatives of a
  data-dependent lookup (what drew seams and a grid along texel edges when the
  curve was a texture read through an ``image`` node).
- **The lobe** is :mod:`pipeline.core.shading.ggx`'s portable lobe: a
  ``generalized_schlick_bsdf`` whose roughness, Fresnel shaping and weight are
  polynomials in ``(ln sigma, ln Ks / mean Kd)``, evaluated with ``vector4`` dot
  products, beside a Lambertian ``oren_nayar_diffuse_bsdf``. Its magnitude is the
  BSDF's ``weight`` (above 1 where Ks is), not a ``multiply`` of the BSDF: MaterialX's
  GLSL clamps that factor to [0, 1].

Every node names its nodedef (``ND_multiply_vector3FA``), so the document means the
same in every MaterialX consumer. :func:`portable_document` builds it;
:mod:`pipeline.core.shading.usd_material` authors it as UsdShade shaders.
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError, StafError
from ..params import PARAMETER_GROUPS, PARAMETER_MINIMUM
from ..staf import StafModel

#: Largest difference allowed between the breakpoint curve and phi, as a share of
#: phi's range (the publish's error budget for a texture, pipeline.publish.encoding).
CURVE_TOLERANCE = 1e-3
#: At most this many breakpoints per curve (16 vector4 groups): a curve that needs
#: more keeps 64 and the report gives its error.
MAX_KNOTS = 64
_LANES = 4  # a vector4's; also the polynomials' powers (ggx.DEGREE + 1)


class _Builder:
    """Adds nodes of named stdlib nodedefs to a document.

    ``node(nodedef, name, **inputs)``: an input's value is a node (its output), a
    ``(node, output)`` pair of a multi-output node, or a plain value typed by the
    nodedef's input.
    """

    def __init__(self, doc, library):
        self.doc, self.library = doc, library  # doc: a document or a nodegraph

    def node(self, nodedef_name: str, name: str, **inputs):
        import MaterialX as mx

        nodedef = self.library.getNodeDef(nodedef_name)
        if nodedef is None:
            raise StafError(f"portable network: the standard library has no {nodedef_name}")
        outputs = nodedef.getActiveOutputs()
        typ = outputs[0].getType() if len(outputs) == 1 else "multioutput"
        node = self.doc.addNode(nodedef.getNodeString(), name, typ)
        node.setNodeDefString(nodedef_name)
        for key, value in inputs.items():
            spec = nodedef.getActiveInput(key)
            if spec is None:
                raise StafError(f"portable network: {nodedef_name} has no input {key!r}")
            if isinstance(value, tuple) and value and isinstance(value[0], mx.Node):
                value, output = value
            else:
                output = None
            if isinstance(value, Interface):
                node.addInput(key, spec.getType()).setInterfaceName(value.name)
            elif isinstance(value, mx.Node):
                inp = node.addInput(key, spec.getType())
                inp.setConnectedNode(value)
                if output:
                    inp.setOutputString(output)
            else:
                node.addInput(key, spec.getType()).setValueString(
                    _value_string(value, spec.getType()))
        return node


def _value_string(value, typ: str) -> str:
    """A value as MaterialX writes it, but with 9 significant digits (float32 exactly):
    MaterialX's Python binding writes 6, which moves a polynomial's coefficients by up to
    1e-6 of their size and its value by more where they cancel."""
    if typ in ("float", "vector2", "vector3", "vector4", "color3", "matrix44"):
        size = {"float": 1, "matrix44": 16}.get(typ) or int(typ[-1])
        values = np.broadcast_to(np.asarray(value, np.float64), (size,)) if size > 1 else \
            np.asarray(value, np.float64).reshape(1)
        return ", ".join(f"{float(v):.9g}" for v in values)
    if typ == "integer":
        return str(int(value))
    return str(value)


# --------------------------------------------------------------------------- curves
def curve_breakpoints(curve, tolerance: float = CURVE_TOLERANCE,
                      max_knots: int = MAX_KNOTS) -> dict:
    """phi's breakpoints for the network: positions ``s`` in [0, 1] over J, the values
    there, and the largest difference from phi (absolute, and as a share of its range).
    """
    span = float(np.ptp(curve.samples))
    s, values, error = curve.breakpoints(tolerance * span, max_knots)
    return {"s": s, "values": values, "error": error,
            "relative_error": error / span if span > 0 else 0.0}


def _segments(knots: dict):
    """``(phi_0, [(starts, widths, slopes), ...])``: the breakpoint curve as groups of
    four segments (the last padded with empty ones)."""
    s, values = knots["s"], knots["values"]
    widths = np.diff(s)
    slopes = np.diff(values) / widths
    pad = (-len(widths)) % _LANES
    starts = np.concatenate([s[:-1], np.ones(pad)])
    widths = np.concatenate([widths, np.zeros(pad)])
    slopes = np.concatenate([slopes, np.zeros(pad)])
    groups = [(starts[i:i + _LANES], widths[i:i + _LANES], slopes[i:i + _LANES])
              for i in range(0, len(starts), _LANES)]
    return float(values[0]), groups


def _curve(b: _Builder, prefix: str, s, knots: dict):
    """``phi(s)`` from its breakpoints; ``s`` a float node (or output) in [0, 1]."""
    phi0, groups = _segments(knots)
    lanes = b.node("ND_convert_float_vector4", f"{prefix}_s4", **{"in": s})
    total = phi0
    for j, (starts, widths, slopes) in enumerate(groups):
        along = b.node("ND_subtract_vector4", f"{prefix}_along{j}", in1=lanes, in2=starts)
        inside = b.node("ND_clamp_vector4", f"{prefix}_inside{j}", **{"in": along},
                        low=0.0, high=widths)
        rise = b.node("ND_dotproduct_vector4", f"{prefix}_rise{j}", in1=inside, in2=slopes)
        total = b.node("ND_add_float", f"{prefix}_phi{j}", in1=rise, in2=total)
    return total


# --------------------------------------------------------------------------- parameters
def _map(b: _Builder, name: str, nodedef: str, path: str, colour: bool):
    from ..color import COLOR_SPACES

    node = b.node(nodedef, name, file=path, filtertype="linear", uaddressmode="clamp",
                  vaddressmode="clamp")
    if colour:
        node.getInput("file").setColorSpace(COLOR_SPACES["colour"])
    return node


def _fraction(b: _Builder, prefix: str, colour: bool, R, O, now, j_min, j_max):
    """``s = clamp((R t - O - j_min) / (j_max - j_min), 0, 1)``, per channel for colour."""
    j_min, j_max = np.asarray(j_min, np.float64), np.asarray(j_max, np.float64)
    if np.any(j_max <= j_min):
        raise InputError(f"portable network: {prefix}: J is empty ({j_min} .. {j_max})")
    t = "vector3" if colour else "float"
    rt = b.node(f"ND_multiply_{t}FA" if colour else "ND_multiply_float", f"{prefix}_rt",
                in1=R, in2=now)
    effective = b.node(f"ND_subtract_{t}", f"{prefix}_effective_time", in1=rt, in2=O)
    shifted = b.node(f"ND_subtract_{t}", f"{prefix}_from_start", in1=effective, in2=j_min)
    scaled = b.node(f"ND_multiply_{t}", f"{prefix}_fraction", in1=shifted,
                    in2=1.0 / (j_max - j_min))
    return b.node(f"ND_clamp_{t}FA" if colour else "ND_clamp_float", f"{prefix}_s",
                  **{"in": scaled}, low=0.0, high=1.0)


def _group_value(b: _Builder, group: str, tex: dict, curve_sets, now, labels, report):
    """A parameter group's value: ``A phi(s) + D`` (per channel for Kd); with several
    curve sets, each set's value masked by its label, summed."""
    colour = len(PARAMETER_GROUPS[group]) == 3
    t, v = ("color3", "vector3") if colour else ("float", "float")
    maps = {f: _map(b, f"{group}_{f}", f"ND_image_{t if f in 'AD' else v}", tex[f],
                    colour and f in "AD") for f in "ADRO"}
    total = None
    for c, curves in enumerate(curve_sets):
        tag = f"{group}{c if c else ''}"
        s = _fraction(b, tag, colour, maps["R"], maps["O"], now,
                      [cv.domain[0] for cv in curves], [cv.domain[1] for cv in curves])
        parts = b.node("ND_separate3_vector3", f"{tag}_s_parts", **{"in": s}) \
            if colour else None
        phis = []
        for ch, curve in enumerate(curves):
            knots = curve_breakpoints(curve)
            report.append({"group": group, "channel": ch, "curve_set": c,
                           "breakpoints": len(knots["s"]), "samples": curve.n_samples,
                           "relative_error": float(knots["relative_error"])})
            source = (parts, f"out{'xyz'[ch]}") if colour else s
            phis.append(_curve(b, f"{tag}_{'rgb'[ch]}" if colour else tag, source, knots))
        phi = b.node("ND_combine3_color3", f"{tag}_phi", in1=phis[0], in2=phis[1],
                     in3=phis[2]) if colour else phis[0]
        scaled = b.node(f"ND_multiply_{t}", f"{tag}_scaled", in1=maps["A"], in2=phi)
        value = b.node(f"ND_add_{t}", f"{tag}_value", in1=scaled, in2=maps["D"])
        if len(curve_sets) > 1:
            mask = _label_mask(b, f"{tag}_in_set", labels, c)
            value = b.node(f"ND_multiply_{t}FA" if colour else "ND_multiply_float",
                           f"{tag}_masked", in1=value, in2=mask)
        total = value if total is None else b.node(f"ND_add_{t}", f"{tag}_sum", in1=total,
                                                   in2=value)
    return total


def _label_mask(b: _Builder, name: str, labels: str, c: int):
    """1 where the label map, rounded, is curve set ``c``, else 0. Rounded: a renderer may
    filter the map whatever its filter type says (llvmpipe's anisotropic filter mixes a
    tenth of each neighbour into a texel's centre), and a label must stay a label."""
    label = b.node("ND_image_float", f"{name}_label", file=labels, filtertype="closest",
                   uaddressmode="clamp", vaddressmode="clamp")
    rounded = b.node("ND_round_float", f"{name}_rounded", **{"in": label})
    return b.node("ND_ifequal_float", name, value1=rounded, value2=float(c), in1=1.0, in2=0.0)


# --------------------------------------------------------------------------- the lobe
# OpenUSD's hdMtlx (the MaterialX half of Storm, and of other Hydra renderers) walks a
# network once per path from its terminal (_GatherUpstreamNodes keeps no record of the
# nodes it has walked), so its time grows with the number of paths, not of nodes: a
# value read by two nodes of a chain doubles it at every step (a chain of 14 x * x took
# 170 s before Storm drew its first frame). Every value here is therefore read as few
# times as it can be: the polynomials' powers come from one ``power`` node each, and each
# parameter reads them once (``U . (C V)``, the matrix a ``constant``: Storm bakes those
# into the shader, where a matrix input's value would be lost).
def _powers(b: _Builder, name: str, value, bounds):
    """``(1, x, x^2, x^3)`` of ``x``: ``ln value`` clamped to ``bounds``, onto [1, 2] (a
    positive base: ``power`` is undefined below 0)."""
    low, high = (float(x) for x in bounds)
    clamped = b.node("ND_clamp_float", f"{name}_clamped", **{"in": value}, low=low, high=high)
    log = b.node("ND_ln_float", f"{name}_ln", **{"in": clamped})
    x = b.node("ND_remap_float", name, **{"in": log}, inlow=float(np.log(low)),
               inhigh=float(np.log(high)), outlow=1.0, outhigh=2.0)
    lanes = b.node("ND_convert_float_vector4", f"{name}_lanes", **{"in": x})
    return b.node("ND_power_vector4", f"{name}_powers", in1=lanes,
                  in2=np.arange(_LANES, dtype=np.float64))


def _polynomial(b: _Builder, name: str, u_powers, v_powers, coefficients):
    """``sum_ij c[i][j] u^i v^j`` as ``U . (C V)``."""
    # MaterialX multiplies row vectors (V M): the matrix's row j holds c[.][j].
    rows = np.asarray(coefficients, np.float64).T
    matrix = b.node("ND_constant_matrix44", f"{name}_coefficients", value=rows.ravel())
    rows_at_v = b.node("ND_transformmatrix_vector4", f"{name}_at_v", **{"in": v_powers},
                       mat=matrix)
    return b.node("ND_dotproduct_vector4", name, in1=u_powers, in2=rows_at_v)


def _surface(b: _Builder, kd, ks, sigma):
    """The surface shader of ``Kd``, ``Ks``, ``sigma`` (clamped to their physical range)."""
    kd = b.node("ND_max_color3FA", "Kd_valid", in1=kd, in2=PARAMETER_MINIMUM[0])
    ks = b.node("ND_max_float", "Ks_valid", in1=ks, in2=PARAMETER_MINIMUM[3])
    sigma = b.node("ND_max_float", "sigma_valid", in1=sigma, in2=PARAMETER_MINIMUM[4])
    return b.node("ND_surface", "surface", bsdf=_bsdf(b, kd, ks, sigma))


def _bsdf(b: _Builder, kd, ks, sigma, *, normal=None, weight=None):
    """The portable BRDF of valid ``Kd``, ``Ks``, ``sigma``: Lambertian ``Kd`` plus the
    portable lobe. ``normal``: the shading normal (default the geometry's, world
    space); ``weight``: a scale of the whole BSDF (default 1)."""
    from . import ggx

    if ggx.DEGREE + 1 != _LANES:
        raise StafError(f"portable network: the lobe's polynomials need degree {_LANES - 1}")
    shading = {} if normal is None else {"normal": normal}
    diffuse = b.node("ND_oren_nayar_diffuse_bsdf", "diffuse", color=kd, roughness=0.0,
                     **shading, **({} if weight is None else {"weight": weight}))
    kd_vector = b.node("ND_convert_color3_vector3", "Kd_vector", **{"in": kd})
    kd_mean = b.node("ND_dotproduct_vector3", "Kd_mean", in1=kd_vector, in2=1.0 / 3.0)
    kd_floor = b.node("ND_max_float", "Kd_mean_floor", in1=kd_mean, in2=1e-6)
    k = b.node("ND_divide_float", "k", in1=ks, in2=kd_floor)
    u = _powers(b, "u", sigma, ggx.SIGMA_RANGE)
    v = _powers(b, "v", k, ggx.K_RANGE)
    q = {p: _polynomial(b, p, u, v, c)
         for p, c in zip(ggx.PARAMETERS, ggx.mapping()["coefficients"], strict=True)}
    # N.V through viewdirection (from the viewer to the surface): the lobe's weight over it.
    if normal is None:
        normal = b.node("ND_normal_vector3", "normal_world", space="world")
    view = b.node("ND_viewdirection_vector3", "view_world", space="world")
    towards = b.node("ND_dotproduct_vector3", "view_dot_normal", in1=normal, in2=view)
    n_dot_v = b.node("ND_clamp_float", "n_dot_v", **{"in": b.node(
        "ND_multiply_float", "n_dot_v_signed", in1=towards, in2=-1.0)}, low=0.0, high=1.0)
    grazing = b.node("ND_subtract_float", "one_minus_n_dot_v", in1=1.0, in2=n_dot_v)
    tilt = b.node("ND_multiply_float", "view_tilt", in1=q["view"], in2=grazing)
    exponent_w = b.node("ND_add_float", "log_weight_at_view", in1=q["log_weight"], in2=tilt)
    sigma2 = b.node("ND_power_float", "sigma2", in1=sigma, in2=2.0)
    ks_sigma2 = b.node("ND_multiply_float", "Ks_sigma2", in1=ks, in2=sigma2)
    lobe_weight = b.node("ND_multiply_float", "lobe_weight", in1=ks_sigma2, in2=b.node(
        "ND_exp_float", "weight_factor", **{"in": exponent_w}))
    scale = b.node("ND_multiply_float", "lobe_scale", in1=lobe_weight,
                   in2=1.0 / ggx.FRESNEL_SCALE)
    if weight is not None:
        scale = b.node("ND_multiply_float", "lobe_scale_weighted", in1=scale, in2=weight)
    alpha = b.node("ND_multiply_float", "alpha", in1=sigma, in2=b.node(
        "ND_exp_float", "alpha_factor", **{"in": q["log_alpha"]}))
    roughness = b.node("ND_convert_float_vector2", "roughness", **{"in": alpha})
    ratio = b.node("ND_exp_float", "fresnel_ratio", **{"in": q["log_fresnel_ratio"]})
    color90 = b.node("ND_convert_float_color3", "color90", **{"in": b.node(
        "ND_multiply_float", "color90_value", in1=ratio, in2=ggx.FRESNEL_SCALE)})
    exponent = b.node("ND_exp_float", "fresnel_exponent", **{"in": q["log_exponent"]})
    # The magnitude goes in the BSDF's weight: a multiply node clamps its factor to 1
    # (genglsl's mx_multiply_bsdf_float), and in the Fresnel colours it would turn the
    # energy compensation on.
    lobe = b.node("ND_generalized_schlick_bsdf", "specular", weight=scale,
                  color0=ggx.FRESNEL_SCALE, color90=color90, exponent=exponent,
                  roughness=roughness, **shading)
    return b.node("ND_add_bsdf", "brdf", in1=diffuse, in2=lobe)


class Interface:
    """An input of the nodegraph being built, for :class:`_Builder` to connect by name."""

    def __init__(self, name: str):
        self.name = name


def bsdf_nodegraph_xml() -> str:
    """``NG_staf_bsdf``, the library's stdlib implementation of ``ND_staf_bsdf`` (targets
    without its GLSL source): the portable BRDF of the nodedef's inputs, as XML."""
    import MaterialX as mx

    from .materialx import standard_libraries

    library = standard_libraries()
    doc = mx.createDocument()
    doc.importLibrary(library)
    graph = doc.addNodeGraph("NG_staf_bsdf")
    graph.setNodeDefString("ND_staf_bsdf")
    graph.setDocString("The portable BRDF (pipeline.core.shading.portable): Lambertian Kd "
                       "plus a generalized_schlick_bsdf fitted to the Gaussian lobe by "
                       "pipeline.core.shading.ggx.")
    b = _Builder(graph, library)
    brdf = _bsdf(b, Interface("Kd"), Interface("Ks"), Interface("sigma"),
                 normal=Interface("normal"), weight=Interface("weight"))
    graph.addOutput("out", "BSDF").setConnectedNode(brdf)
    text = mx.writeToXmlString(doc)
    body = text[text.index("<nodegraph"):text.index("</nodegraph>") + len("</nodegraph>")]
    return "  " + body + "\n"  # the rest of its lines keep the document's indentation


# --------------------------------------------------------------------------- document
def portable_document(model: StafModel, textures: dict, *, time: float = 0.0,
                      name: str = "STAF", unlit: str | None = None):
    """A document with one material evaluating ``model`` at global ``time`` (scaled and
    offset by the geometry's time primvars) from standard-library nodes only.

    Parameters
    ----------
    textures
        Per parameter group the factor maps' paths (``"A"``, ``"D"``, ``"R"``, ``"O"``),
        and ``"labels"`` for a model with several curve sets: the layout
        :func:`pipeline.core.shading.materialx.bake_textures` returns and
        :func:`pipeline.core.shading.usd_material.define_material` takes.
    unlit
        ``None`` for the lobe; a parameter group (``"Kd"``, ``"Ks"``, ``"sigma"``) for an
        unlit material whose emission is that group's value at the global ``time``,
        without the time primvars (to check the curves and maps against ``staf eval``).

    Returns
    -------
    ``(doc, material, report)``: the document (keep it alive: MaterialX elements hold it
    weakly), its material node, and per curve its breakpoints and their error.
    """
    import MaterialX as mx

    from .materialx import _effective_time, _global_time, standard_libraries, validate

    library = standard_libraries()
    doc = mx.createDocument()
    doc.importLibrary(library)
    b = _Builder(doc, library)
    # An unlit check is drawn in texture space, where no geometry carries the time
    # primvars: it reads the global time alone (as the library's unlit materials do).
    now = _global_time(doc, time) if unlit else _effective_time(doc, time)
    report: list[dict] = []
    values = {}
    for group, ks in PARAMETER_GROUPS.items():
        curve_sets = [[curves[k] for k in ks] for curves in model.curve_sets]
        values[group] = _group_value(b, group, textures[group], curve_sets, now,
                                     textures[group].get("labels"), report)
    if unlit is None:
        shader = _surface(b, values["Kd"], values["Ks"], values["sigma"])
    elif unlit in values:
        value = values[unlit] if unlit == "Kd" else b.node(
            "ND_convert_float_color3", f"{unlit}_color", **{"in": values[unlit]})
        shader = b.node("ND_surface_unlit", "surface", emission_color=value)
    else:
        raise InputError(f"unlit: unknown parameter group {unlit!r}")
    material = doc.addMaterialNode(name, shader)
    validate(doc)
    return doc, material, report


__all__ = ["CURVE_TOLERANCE", "MAX_KNOTS", "curve_breakpoints", "portable_document"]
