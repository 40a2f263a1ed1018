"""Tracking options shared by ``hoi track`` and ``hoi process`` (start hints, objects, segmentation).

``--hand-start X,Y,Z``  known first-frame palm position, table frame, metres
``--hand-roi x,y,w,h``  first-frame region holding the hand, pixels (x, y top-left; w, h > 0)
``--object CLASS``      a known built-in class (one of :data:`tracking.types.OBJECT_CLASSES`)
``--object NAME=mesh``  the user's own object (PLY/OBJ/STL, optional YAML beside it; repeatable)
``--object-colour``     use the object colour box as an optional cue
``--segmentation detect|colour``  real-recording detection (default) or the thesis's lab set-up
``--hand-length MM``    the user's hand length, wrist to middle fingertip, millimetres
``--work-width PX|full``  working width of every per-frame stage (default 320; 640 or full: VGA untouched)

Bad values are argparse usage errors (exit code 2) naming the flag, what was expected and what
was found; a user mesh is loaded and checked while the arguments are parsed
(:func:`tracking.object_classify.load_user_object`), so a missing or malformed mesh stops the
command before any work.
"""

from __future__ import annotations

import argparse
import math
import os
from typing import Any

from tracking.types import OBJECT_CLASSES

SEGMENTATION_MODES = ("detect", "colour")


def usable_cores() -> int:
    """CPU cores this process may run on (its affinity where the platform has one): the default
    number of threads scoring the tracker's hypotheses (:func:`tracking.objective.set_workers`)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:          # not on Linux
        return os.cpu_count() or 1


def positive_int(text: str) -> int:
    """argparse type: a whole number >= 1 (usage error naming what was found otherwise)."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}")
    return v


def _numbers(text: str, n: int, what: str) -> list[float]:
    parts = [p.strip() for p in str(text).split(",")]
    try:
        vals = [float(p) for p in parts]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected {what}, got {text!r} (not numbers)") from None
    if len(vals) != n:
        raise argparse.ArgumentTypeError(f"expected {what}, got {text!r} ({len(vals)} number"
                                         f"{'' if len(vals) == 1 else 's'})")
    if not all(math.isfinite(v) for v in vals):
        raise argparse.ArgumentTypeError(f"expected {what} (finite), got {text!r}")
    return vals


def hand_start(text: str) -> tuple[float, float, float]:
    """``"X,Y,Z"`` (table frame, metres) -> ``(x, y, z)``."""
    x, y, z = _numbers(text, 3, "X,Y,Z: 3 numbers in metres in the table frame, like 0.1,0.05,0.08")
    if not -5.0 <= z <= 5.0 or max(abs(x), abs(y)) > 5.0:
        raise argparse.ArgumentTypeError(f"expected metres within 5 m of the table origin, got {text!r} "
                                         f"(millimetres?)")
    return x, y, z


def hand_roi(text: str) -> tuple[int, int, int, int]:
    """``"x,y,w,h"`` (first-frame pixels) -> ``(x, y, w, h)``."""
    what = "x,y,w,h: 4 whole pixel numbers (top-left corner, width, height) like 200,120,80,80"
    vals = _numbers(text, 4, what)
    if any(v != int(v) for v in vals):
        raise argparse.ArgumentTypeError(f"expected {what}, got {text!r} (not whole numbers)")
    x, y, w, h = (int(v) for v in vals)
    if x < 0 or y < 0 or w <= 0 or h <= 0:
        raise argparse.ArgumentTypeError(f"expected x, y >= 0 and w, h > 0, got {text!r}")
    return x, y, w, h


def hand_length(text: str) -> float:
    """``"MM"`` (wrist to middle fingertip, millimetres) -> metres."""
    (v,) = _numbers(text, 1, "a hand length in millimetres (wrist to middle fingertip), like 185")
    if not 100.0 <= v <= 300.0:
        raise argparse.ArgumentTypeError(f"expected 100-300 mm (wrist to middle fingertip), got {text!r}"
                                         + (" (metres? give millimetres)" if v < 1 else ""))
    return v / 1000.0


def object_spec(text: str) -> tuple[str, str | None]:
    """``"CLASS"`` -> ``(CLASS, None)``; ``"NAME=mesh.ply"`` -> ``(NAME, absolute mesh path)``.

    The mesh (and its YAML, if any) is loaded once to check it.
    """
    from tracking.object_classify import load_user_object, parse_object_arg
    from tracking.types import ObjectModelError

    if "=" not in text:
        if text not in OBJECT_CLASSES:
            raise argparse.ArgumentTypeError(
                f"expected a built-in class (one of {', '.join(OBJECT_CLASSES)}) or NAME=path/to/mesh.ply, "
                f"got {text!r}")
        return text, None
    try:
        name, path = parse_object_arg(text)
    except ObjectModelError as exc:
        raise argparse.ArgumentTypeError(str(exc).removeprefix("--object ").removeprefix("--object: ")) from None
    if not path.is_file():
        raise argparse.ArgumentTypeError(f"expected an existing mesh file for {name!r}, got {str(path)!r} (not found)")
    try:
        load_user_object(name, path)
    except ObjectModelError as exc:
        raise argparse.ArgumentTypeError(f"{text!r}: {exc}") from None
    return name, str(path.resolve())


class _ObjectAction(argparse.Action):
    """Collect ``--object`` values; at most one built-in CLASS, user names unique."""

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace, value: Any,
                 option_string: str | None = None) -> None:
        items = list(getattr(namespace, self.dest, None) or [])
        name, path = value
        if path is None and any(p is None for _, p in items):
            parser.error(f"argument {option_string}: expected at most one built-in CLASS, got "
                         f"{[n for n, p in items if p is None][0]!r} and {name!r}")
        if path is not None and any(n == name and p is not None for n, p in items):
            parser.error(f"argument {option_string}: expected each NAME once, got {name!r} twice")
        items.append(value)
        setattr(namespace, self.dest, items)


def work_width(text: str) -> int | str:
    """argparse type: ``--work-width`` pixels (>= 64) or ``full`` (no reduction)."""
    if str(text).strip().lower() == "full":
        return "full"
    v = int(text) if str(text).strip().lstrip("-").isdigit() else 0
    if v < 64:
        raise argparse.ArgumentTypeError(f"expected a width in pixels (>= 64) or 'full', got {text!r}")
    return v


def add_tracking_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the shared tracking options to a sub-command's parser."""
    parser.add_argument("--object", dest="objects", type=object_spec, action=_ObjectAction, default=[],
                        metavar="CLASS|NAME=MESH",
                        help="a known built-in object class (mug, cup, ...), or your own object as "
                             "NAME=mesh.ply|.obj|.stl (a YAML beside it gives units, symmetry, grasps); "
                             "repeatable (default: found among the built-in models)")
    parser.add_argument("--hand-start", type=hand_start, default=None, metavar="X,Y,Z",
                        help="known first-frame palm position in the table frame, metres")
    parser.add_argument("--hand-roi", type=hand_roi, default=None, metavar="x,y,w,h",
                        help="first-frame region (pixels) that holds the hand")
    parser.add_argument("--hand-length", type=hand_length, default=None, metavar="MM",
                        help="the user's hand length, wrist to middle fingertip, millimetres (the hand "
                             "model is scaled to it; default: an average adult hand, about 185)")
    parser.add_argument("--object-colour", "--object-color", dest="object_colour", action="store_true",
                        help="use the object colour box (blue) as an optional cue")
    parser.add_argument("--segmentation", choices=SEGMENTATION_MODES, default=None,
                        help="detect: hand and objects of real recordings (default); colour: the "
                             "thesis's lab set-up (skin colour box, blue-painted object)")
    parser.add_argument("--work-width", type=work_width, default=None, metavar="PX|full",
                        help="frames wider than PX are reduced by an integer factor before every "
                             "per-frame stage (default 320: VGA tracked at 320x240, about 1.3x faster than "
                             "full resolution); full: no reduction")


def tracking_options(args: argparse.Namespace) -> dict[str, Any]:
    """The parsed options as keyword arguments of :class:`tracking.track.TrackConfig`.

    Only given options appear (the tracker keeps its defaults for the others).
    """
    kw: dict[str, Any] = {}
    objects = list(getattr(args, "objects", None) or [])
    classes = [n for n, p in objects if p is None]
    if classes:
        kw["obj_class"] = classes[0]
    users = tuple((n, str(p)) for n, p in objects if p is not None)
    if users:
        kw["user_objects"] = users
    if getattr(args, "hand_start", None) is not None:
        kw["hand_start_table"] = tuple(args.hand_start)
    if getattr(args, "hand_roi", None) is not None:
        kw["hand_roi"] = tuple(args.hand_roi)
    if getattr(args, "hand_length", None) is not None:
        kw["hand_length_m"] = float(args.hand_length)
    if getattr(args, "object_colour", False):
        kw["object_colour"] = True
    if getattr(args, "segmentation", None) is not None:
        kw["segmentation"] = args.segmentation
    if getattr(args, "work_width", None) is not None:
        kw["work_width_px"] = None if args.work_width == "full" else int(args.work_width)
    return kw

