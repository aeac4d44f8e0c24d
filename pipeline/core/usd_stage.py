"""Opening USD layers the way every reader here needs: one-line errors, nothing on stderr.

OpenUSD reports a layer it cannot parse by raising ``Tf.ErrorException`` (its
message: each error's function, line and file, then the reason), and a
reference or payload it cannot resolve only by printing a warning while the
stage composes and going on without it: a shot that references a missing
asset renders its props grey and exits 0. :func:`open_stage` turns both into
an :class:`InputError` naming the layer and the first problem, and keeps
USD's own printing off the user's stderr (one line per failure).
"""

from __future__ import annotations

import os
import re
import sys
from collections.abc import Iterator
from pathlib import Path

from .errors import InputError
from .manifest import check_published_layers
from .stderr import captured_stderr


def usd_error_reasons(exc: BaseException) -> list[str]:
    """The reasons of a ``Tf.ErrorException`` ("Error in 'f' at line N in file F :
    'reason'" per error), each on one line (the whole text when it has no such parts)."""
    try:
        text = " ".join(str(exc).split())
    except UnicodeDecodeError:  # OpenUSD quotes a damaged layer's bytes into its message
        return ["its text is not valid UTF-8 (a damaged or binary file)"]
    parts = [p for p in re.split(r"\s*Error in '[^']*' at line \d+ in file \S+ : ", text) if p]
    return [p.strip().strip("'").strip() for p in parts] or [text]


def usd_error_reason(exc: BaseException) -> str:
    """The first of :func:`usd_error_reasons`."""
    return usd_error_reasons(exc)[0]


def open_stage(path: str | os.PathLike, *, load_all: bool = True):
    """Open a USD layer as a stage, with the STAF schema registered.

    Raises
    ------
    InputError
        Naming ``path`` when it is missing, cannot be parsed, or composes with
        errors (a reference, payload or sublayer that does not resolve: the
        first one, with the prim that introduces it); naming the file when a
        published version it reaches fails its manifest
        (:func:`pipeline.core.manifest.check_published_layers`).
    """
    from pxr import Tf, Usd

    from .shading.schema import register

    register()  # the TimeVaryingMaterial schema, before USD's registry starts
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such USD file")
    held: list = []  # the layers the check read, alive until the stage has them too
    check_published_layers(path, opened=held)  # a damaged version is named, never parsed
    try:
        with captured_stderr() as printed:
            stage = Usd.Stage.Open(str(path), Usd.Stage.LoadAll if load_all
                                   else Usd.Stage.LoadNone)
    except Tf.ErrorException as exc:
        raise InputError(f"{path}: cannot open as USD ({usd_error_reason(exc)})") from None
    if stage is None:
        raise InputError(f"{path}: cannot open as USD")
    errors = stage.GetCompositionErrors()
    if errors:
        more = f" (and {len(errors) - 1} more)" if len(errors) > 1 else ""
        raise InputError(f"{path}: {' '.join(str(errors[0]).split())}{more}")
    for line in printed:  # what USD had to say about a stage that did open
        print(line, file=sys.stderr)
    return stage


#: Image width of a render whose stage names no resolution (``UsdRenderSettings``);
#: its height follows the camera's aperture aspect.
DEFAULT_IMAGE_WIDTH = 512


def render_settings(stage) -> tuple[str | None, tuple[int, int] | None]:
    """The camera path and ``(width, height)`` of the stage's ``UsdRenderSettings``
    (``None`` for what it does not say)."""
    from pxr import UsdRender

    settings = UsdRender.Settings.GetStageRenderSettings(stage)
    if not settings:
        return None, None
    targets = settings.GetCameraRel().GetTargets()
    res = settings.GetResolutionAttr().Get()
    return (str(targets[0]) if targets else None), (tuple(res) if res else None)


def rendered_prims(stage, code: float | None = None) -> Iterator:
    """The prims a renderer draws at time ``code`` (default: the default time), in
    traversal order: those the default predicate keeps (active, loaded, defined, not
    abstract), instance proxies included, whose visibility is not ``invisible`` and
    whose purpose is ``default`` or ``render``. A ``UsdGeom.PointInstancer`` is
    yielded, its subtree is not: its prototypes are drawn through its instances only
    (:func:`instance_placements`)."""
    from pxr import Usd, UsdGeom

    time = Usd.TimeCode.Default() if code is None else Usd.TimeCode(code)
    it = iter(Usd.PrimRange(stage.GetPseudoRoot(),
                            Usd.TraverseInstanceProxies(Usd.PrimDefaultPredicate)))
    for prim in it:
        imageable = UsdGeom.Imageable(prim)
        if imageable and (imageable.ComputeVisibility(time) == UsdGeom.Tokens.invisible or
                          imageable.ComputePurpose() not in (UsdGeom.Tokens.default_,
                                                             UsdGeom.Tokens.render)):
            it.PruneChildren()
            continue
        if prim.IsA(UsdGeom.PointInstancer):
            it.PruneChildren()
        yield prim


def instance_placements(instancer, code: float | None = None):
    """Where a ``UsdGeom.PointInstancer`` puts its prototypes at time ``code``.

    Returns
    -------
    prototypes : list of Usd.Prim
        The prototype roots, by prototype index.
    indices : (K,) int
        Each instance's prototype.
    transforms : (K, 4, 4) float64
        Each instance's transform relative to the instancer, column-vector
        (``p' = M p``), prototype root's own transform included.

    Raises
    ------
    InputError
        A prototype index outside the prototypes, or instance data of different
        lengths (naming the instancer).
    """
    import numpy as np
    from pxr import Usd, UsdGeom

    where = str(instancer.GetPath())
    pi = UsdGeom.PointInstancer(instancer)
    time = Usd.TimeCode.Default() if code is None else Usd.TimeCode(code)
    stage = instancer.GetStage()
    prototypes = [stage.GetPrimAtPath(p) for p in pi.GetPrototypesRel().GetTargets()]
    indices = np.asarray(pi.GetProtoIndicesAttr().Get(time) or [], np.int64)
    if len(indices) and (indices.min() < 0 or indices.max() >= len(prototypes)):
        raise InputError(f"{where}: a protoIndex is outside the {len(prototypes)} prototypes")
    if not all(prototypes):
        raise InputError(f"{where}: a prototype target is not a prim on the stage")
    transforms = np.asarray(pi.ComputeInstanceTransformsAtTime(time, time), np.float64)
    if len(transforms) != len(indices):  # inactive (masked) instances give no transform
        raise InputError(f"{where}: {len(transforms)} instance transforms for "
                         f"{len(indices)} protoIndices (positions and protoIndices differ?)")
    return prototypes, indices, transforms.reshape(-1, 4, 4).transpose(0, 2, 1)
