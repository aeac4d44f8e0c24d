"""The paper's time-varying BRDF as a Mitsuba 3 BSDF plugin (LLVM variants).

Per shading point: each parameter ``p = A phi(clamp_J(R t - O)) + D`` from
the model's factor maps (bitmap textures) and its curve phi (linear
interpolation of its samples over J), clamped to the physical range (Kd, Ks >= 0, sigma >= 1e-4, as
:meth:`~pipeline.core.staf.StafModel.evaluate` does), then the paper's BRDF in
white-standard units (DESIGN.md section 2)::

    f = (Kd + Ks / (4 cos_i cos_o) exp(-(theta_h / sigma)^2)) / pi

with ``theta_h`` from ``atan2`` (finite at the normal) and sigma floored at
1e-4 rad (no NaN as sigma -> 0). The global time is ``dr.opaque``: changing
it (:meth:`StafBSDF.set_time`) does not recompile the kernels.

Sampling mixes cosine-weighted diffuse directions with half vectors drawn
from the Gaussian lobe (Rayleigh-distributed ``theta_h``), weighted by the
texel's diffuse and specular albedo estimates.
"""

from __future__ import annotations

import numpy as np

from ..core.interrupts import native, uncut
from ..core.params import N_PARAMETERS, PARAMETER_MINIMUM
from ..core.shading.materialx import TIME_PRIMVARS
from ..core.staf import StafModel

SIGMA_FLOOR = 1e-4
#: The shape attributes the BSDF scales and offsets the global time by, per shading
#: point (the time primvars: per vertex on meshes, uniform textures on spheres); a
#: shape without them: 1 and 0.
TIME_ATTRIBUTES = {f"vertex_{name}": default for name, default in TIME_PRIMVARS.items()}
_MODELS: dict[str, StafModel] = {}


def model_key(model: StafModel) -> str:
    """A key for ``{"type": "staf", "model": key}`` in a Mitsuba scene dict (Mitsuba's
    properties hold no Python objects)."""
    key = f"staf-model-{id(model)}"
    _MODELS[key] = model
    return key


VARIANT_WARNINGS: list[str] = []  # why the variant is not the LLVM one, once per process


def _mi():
    mi = native("mitsuba")  # its nanobind types registered whole, not cut by Ctrl-C
    if not mi.variant():
        with uncut():  # loading a variant registers more of them
            try:
                mi.set_variant("llvm_ad_rgb")
            except (ImportError, AttributeError) as exc:  # no LLVM: slow but exact
                mi.set_variant("scalar_rgb")
                VARIANT_WARNINGS.append(
                    f"Mitsuba's llvm_ad_rgb variant is unavailable "
                    f"({str(exc).splitlines()[0]}); rendering with scalar_rgb, about 300x "
                    "slower (Debian: install libllvm19)")
    return mi


def register(model_textures_filter: str = "bilinear"):
    """Register the ``staf`` BSDF with Mitsuba (for the current variant)."""
    mi = _mi()
    dr = native("drjit")

    class StafBSDF(mi.BSDF):
        def __init__(self, props):
            mi.BSDF.__init__(self, props)
            self.model: StafModel = _MODELS[props["model"]]
            self.time = dr.opaque(mi.Float, float(props.get("time", 0.0)))
            model = self.model
            filt = props.get("filter_type", model_textures_filter)
            self.maps = {}
            for name in ("A", "D", "R", "O"):
                data = np.asarray(getattr(model, name), np.float32)
                self.maps[name] = [mi.load_dict({
                    "type": "bitmap", "raw": True, "filter_type": filt,
                    "wrap_mode": "clamp",
                    # Mitsuba's bitmap row 0 sits at v = 0; USD's v = 0 is the EXR's
                    # bottom row (DESIGN.md section 4): flip.
                    "data": mi.TensorXf(np.ascontiguousarray(data[::-1, :, k:k + 1]))})
                    for k in range(N_PARAMETERS)]
            # A dynamic array to gather from: mi.Float in the JIT variants, a plain
            # float in scalar ones.
            array = mi.Float if dr.is_jit_v(mi.Float) else dr.scalar.ArrayXf
            # One list of five curves per curve set; a label map picks the set per texel.
            self.curve_sets = [[(array(np.asarray(p.samples, np.float32)),
                                 float(p.domain[0]), float(p.domain[1]), len(p.samples))
                                for p in curves] for curves in model.curve_sets]
            self.labels = None
            if model.n_curves > 1:
                self.labels = mi.load_dict({
                    "type": "bitmap", "raw": True, "filter_type": "nearest",
                    "wrap_mode": "clamp", "data": mi.TensorXf(np.ascontiguousarray(
                        model.labels[::-1, :, None].astype(np.float32)))})
            self.m_components = [mi.BSDFFlags.DiffuseReflection | mi.BSDFFlags.FrontSide,
                                 mi.BSDFFlags.GlossyReflection | mi.BSDFFlags.FrontSide]
            self.m_flags = self.m_components[0] | self.m_components[1]

        def set_time(self, t: float) -> None:
            self.time = dr.opaque(mi.Float, float(t))

        def _phi(self, curve, tp, active):
            samples, j0, j1, n = curve
            s = dr.clip((tp - j0) / (j1 - j0), 0.0, 1.0) * (n - 1)
            i0 = dr.minimum(mi.UInt32(dr.floor(s)), n - 2)
            frac = s - mi.Float(i0)
            return dr.lerp(self._gather(samples, i0, active),
                           self._gather(samples, i0 + 1, active), frac)

        def _params(self, si, active):
            out = []
            label = None if self.labels is None else \
                dr.round(self.labels.eval_1(si, active))
            scale, offset = (self._attribute(si, name, default, active)
                             for name, default in TIME_ATTRIBUTES.items())
            now = dr.fma(self.time, scale, offset)  # t' of the prim, instance or vertex
            for k in range(N_PARAMETERS):
                a, d, r, o = (self.maps[n][k].eval_1(si, active) for n in ("A", "D", "R", "O"))
                tp = r * now - o
                phi = self._phi(self.curve_sets[0][k], tp, active)
                for c in range(1, len(self.curve_sets)):
                    phi = dr.select(label == c, self._phi(self.curve_sets[c][k], tp, active),
                                    phi)
                # The physical range (Kd, Ks >= 0, sigma >= 1e-4), as StafModel.evaluate.
                out.append(dr.maximum(a * phi + d, PARAMETER_MINIMUM[k]))
            return out

        @staticmethod
        def _attribute(si, name, default, active):
            """The shape's attribute ``name`` at ``si``, ``default`` where it has none."""
            if dr.is_jit_v(mi.Float):  # a call on every shape: those without it give 0
                return dr.select(si.shape.has_attribute(name, active),
                                 si.shape.eval_attribute_1(name, si, active), default)
            if si.shape.has_attribute(name, active):  # scalar: one shape, which may throw
                return si.shape.eval_attribute_1(name, si, active)
            return mi.Float(default)

        @staticmethod
        def _gather(samples, index, active):
            if dr.is_jit_v(mi.Float):
                return dr.gather(mi.Float, samples, index, active)
            return mi.Float(samples[int(index)])  # scalar variants: one lookup

        def _rho(self, params, wi, wo):
            kd = mi.Color3f(params[0], params[1], params[2])
            ks, sigma = params[3], dr.maximum(params[4], SIGMA_FLOOR)
            cos_i, cos_o = mi.Frame3f.cos_theta(wi), mi.Frame3f.cos_theta(wo)
            h = dr.normalize(wi + wo)
            theta_h = dr.atan2(dr.sqrt(dr.fma(h.x, h.x, h.y * h.y)), h.z)
            lobe = ks * dr.exp(-dr.square(theta_h / sigma)) / \
                dr.maximum(4 * cos_i * cos_o, 1e-12)
            return kd + lobe, cos_i, cos_o

        def _weights(self, params):
            kd = (params[0] + params[1] + params[2]) / 3
            spec = dr.clip(params[3] * 0.25, 0.0, 1e3)
            w = spec / dr.maximum(kd + spec, 1e-12)
            return dr.clip(w, 0.05, 0.95)

        def eval(self, ctx, si, wo, active=True):
            params = self._params(si, active)
            rho, cos_i, cos_o = self._rho(params, si.wi, wo)
            value = rho * dr.inv_pi * cos_o
            return dr.select(active & (cos_i > 0) & (cos_o > 0), value, 0.0)

        def _lobe_pdf(self, sigma, wi, wo):
            h = dr.normalize(wi + wo)
            theta = dr.atan2(dr.sqrt(dr.fma(h.x, h.x, h.y * h.y)), h.z)
            sin_t = dr.maximum(dr.sin(theta), 1e-7)
            p_theta = 2 * theta / dr.square(sigma) * dr.exp(-dr.square(theta / sigma))
            pdf_h = p_theta * dr.inv_two_pi / sin_t
            return pdf_h / dr.maximum(4 * dr.abs(dr.dot(wi, h)), 1e-12)

        def pdf(self, ctx, si, wo, active=True):
            params = self._params(si, active)
            w = self._weights(params)
            sigma = dr.maximum(params[4], SIGMA_FLOOR)
            cos_i, cos_o = mi.Frame3f.cos_theta(si.wi), mi.Frame3f.cos_theta(wo)
            pdf = (1 - w) * cos_o * dr.inv_pi + w * self._lobe_pdf(sigma, si.wi, wo)
            return dr.select(active & (cos_i > 0) & (cos_o > 0), pdf, 0.0)

        def sample(self, ctx, si, sample1, sample2, active=True):
            params = self._params(si, active)
            w = self._weights(params)
            sigma = dr.maximum(params[4], SIGMA_FLOOR)
            # Diffuse: cosine hemisphere. Glossy: a Rayleigh half-angle around the normal.
            wo_diffuse = mi.warp.square_to_cosine_hemisphere(sample2)
            theta = sigma * dr.sqrt(-dr.log(dr.maximum(1 - sample2.x, 1e-12)))
            phi = dr.two_pi * sample2.y
            st, ct = dr.sin(theta), dr.cos(theta)
            h = mi.Vector3f(st * dr.cos(phi), st * dr.sin(phi), ct)
            wo_lobe = mi.reflect(si.wi, h)
            glossy = sample1 < w
            wo = dr.select(glossy, wo_lobe, wo_diffuse)
            bs = mi.BSDFSample3f()
            bs.wo = wo
            cos_i, cos_o = mi.Frame3f.cos_theta(si.wi), mi.Frame3f.cos_theta(wo)
            bs.pdf = (1 - w) * cos_o * dr.inv_pi + w * self._lobe_pdf(sigma, si.wi, wo)
            bs.eta = 1.0
            bs.sampled_type = mi.UInt32(dr.select(glossy, +mi.BSDFFlags.GlossyReflection,
                                                  +mi.BSDFFlags.DiffuseReflection))
            bs.sampled_component = dr.select(glossy, mi.UInt32(1), mi.UInt32(0))
            rho, _, _ = self._rho(params, si.wi, wo)
            ok = active & (cos_i > 0) & (cos_o > 0) & (bs.pdf > 0)
            weight = rho * dr.inv_pi * cos_o / dr.maximum(bs.pdf, 1e-12)
            return bs, dr.select(ok, weight, 0.0)

        def traverse(self, callback):
            pass

        def to_string(self):
            return f"StafBSDF[{self.model.shape[1]}x{self.model.shape[0]}]"

    mi.register_bsdf("staf", lambda props: StafBSDF(props))
    return StafBSDF
