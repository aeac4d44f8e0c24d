"""``staf edit normalize | extrapolate | control | transfer | synthesize``: their
arguments, and the call of :func:`pipeline.edit.commands.edit_command` they make.

That module is imported when a command runs: the editing package imports its edits
(numpy, scipy) with it, which ``staf --help`` must not wait for.
"""

from __future__ import annotations

from pathlib import Path

from ..core import sizes as S
from ..core.errors import InputError
from .common import common, int_in, parameter_list, show, size

#: The options each edit may take, as :class:`~pipeline.edit.run.EditOptions` names them.
_PLAIN_OPTIONS = ("clamp_map", "mask", "scale", "rate_image", "mesh", "mesh_prim",
                  "offset_image", "min_rate", "max_rate", "photo", "align", "absolute",
                  "size", "patch", "overlap", "seed", "timing")


def cmd_edit(args) -> int:
    from ..edit.commands import edit_command

    options = {"parameters": parameter_list(getattr(args, "parameters", None))}
    if args.edit == "extrapolate":
        t0, _, t1 = args.range.partition(":")
        try:
            options["range"] = (float(t0), float(t1))
        except ValueError:
            raise InputError(f"--range {args.range!r}: expected T0:T1") from None
    if getattr(args, "heat_source", None) is not None:
        try:
            u, v, radius = (float(x) for x in args.heat_source.split(","))
        except ValueError:
            raise InputError(f"--heat-source {args.heat_source!r}: expected U,V,RADIUS") \
                from None
        options["heat_source"] = (u, v, radius)
    for key in _PLAIN_OPTIONS:
        if getattr(args, key, None) is not None:
            options[key] = getattr(args, key)
    return show(args, edit_command(args.edit, args.source, args.out, options=options,
                                   overwrite=args.overwrite))


def add_edit(sub) -> None:
    """``staf edit EDIT`` for each edit."""
    edit = sub.add_parser("edit", help="time-varying edits of a model or published asset "
                                       "(the paper's section 6); the input is left untouched"
                          ).add_subparsers(dest="edit", required=True)

    def edit_parser(name, text):
        q = common(edit.add_parser(name, help=text, description=text))
        q.add_argument("source", type=Path, help="model folder or published asset")
        q.add_argument("--out", type=Path, required=True, help="model folder to write")
        q.set_defaults(func=cmd_edit)
        return q

    q = edit_parser("normalize", "uniform evolution: R = 1, O = 0 (every pixel follows phi)")
    q.add_argument("--parameters", help="comma-separated parameters or groups (default all)")
    q = edit_parser("extrapolate", "re-time so that [0, 1] spans global times T0..T1 of the "
                                   "input (effective time clamped to J outside the capture)")
    q.add_argument("--range", required=True, metavar="T0:T1")
    q.add_argument("--clamp-map", type=Path,
                   help="also write EXR maps of when each pixel enters and leaves J")
    q = edit_parser("control", "new rate (and offset) maps from a mask (distance transform), "
                               "a rate image, a virtual heat source or a mesh's curvature")
    q.add_argument("--mask", type=Path, help="image: where change starts (drying footprints)")
    q.add_argument("--scale", type=float, default=4.0,
                   help="mask: distance in texels at which the rate halves (default 4)")
    q.add_argument("--rate-image", type=Path, help="image: the rate field itself")
    q.add_argument("--heat-source", metavar="U,V,RADIUS", help="texture point and radius (st)")
    q.add_argument("--mesh", type=Path, help="USD layer: rate from curvature x edge map")
    q.add_argument("--mesh-prim", help="the mesh prim (default the first mesh)")
    q.add_argument("--offset-image", type=Path, help="image: offsets (default 0)")
    q.add_argument("--min-rate", type=float, default=0.25)
    q.add_argument("--max-rate", type=float, default=2.0)
    q.add_argument("--parameters", help="comma-separated parameters or groups (default all)")
    q = edit_parser("transfer", "carry the time variation onto a new photograph "
                                "(A, D scaled by I_new / I_0)")
    q.add_argument("--photo", type=Path, required=True, help="the new static photograph")
    q.add_argument("--align", action="store_true",
                   help="undo a shift between the photograph and the first frame")
    q.add_argument("--absolute", action="store_true",
                   help="take the photograph's values as they are (default: match the first "
                        "frame's mean brightness)")
    q = edit_parser("synthesize", "a larger time-varying texture (image quilting of the "
                                  "first and last frames)")
    q.add_argument("--size", required=True, metavar="WxH", type=size)
    q.add_argument("--patch", type=int_in(2, S.MAX_SIDE),
                   help="patch size in texels (default a quarter of the input)")
    q.add_argument("--overlap", type=int_in(0, S.MAX_SIDE),
                   help="patch overlap (default a sixth of the patch)")
    q.add_argument("--seed", type=int_in(0, S.MAX_SEED), default=0)
    q.add_argument("--timing", choices=("enlarge", "quilt"), default="enlarge",
                   help="R and O: enlarged smoothly, keeping the sample's overall pattern "
                        "(the paper's; default), or quilted with the same patches, every "
                        "texel changing as an input texel does")
