"""``acvstereo synth``: write synthetic stereo pairs with exact disparity in the standard folder layout.

``OUT/left/NNNNNN.png``, ``OUT/right/NNNNNN.png``, ``OUT/disp/NNNNNN.pfm`` (float32 left disparity),
``OUT/occ/NNNNNN.png`` (255 = left pixel not visible in the right view) and ``OUT/list.txt``
(``left right disparity`` lines relative to OUT): readable as ``folder`` or ``list`` datasets.
Pair ``i`` is item ``i`` of ``SyntheticStereo(n, size, seed, max_disp, generator=..., layout=...)``.
"""
from __future__ import annotations

import argparse
import re
from pathlib import Path

import numpy as np
from tqdm import tqdm

from ..data.synthetic import GENERATORS, LAYOUTS, SyntheticStereo
from ..data.synthetic.photo_textures import photo_bank
from ..errors import InputError
from ..io import write_pfm, write_png_rgb

LIST_FILE = "list.txt"


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "synth", help="generate synthetic stereo pairs with exact disparity",
        description="Write N synthetic pairs (left/, right/, disp/*.pfm, occ/ and list.txt) to OUT. "
                    "Existing files are kept unless --overwrite.",
    )
    parser.add_argument("--out", required=True, metavar="DIR", help="output folder")
    parser.add_argument("--n", type=int, default=100, help="number of pairs (default 100)")
    parser.add_argument("--size", default="256x512", metavar="HxW", help="image size (default 256x512)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    parser.add_argument("--max-disp", type=float, default=192, help="largest disparity to generate (default 192)")
    parser.add_argument("--generator", choices=GENERATORS, default="v2",
                        help="scene generator: v2 (default; textured clutter over the whole disparity range, "
                             "shared camera model) or v1 (the original scenes, reproduced exactly)")
    parser.add_argument("--layout", choices=LAYOUTS, default="clutter",
                        help="v2 scene layout: clutter (default; objects floating over a background) or "
                             "driving (a street seen from a car camera; KITTI-like renders, e.g. --size 320x1024)")
    parser.add_argument("--see-through", type=float, default=0.0, metavar="P",
                        help="driving layout: the probability that a vehicle's windows show what is behind "
                             "them, as real car glass does; the ground truth stays the glass (default 0)")
    parser.add_argument("--reflections", type=float, default=0.0, metavar="P",
                        help="driving layout: the probability that a vehicle's glass and paint mirror the sky "
                             "and tree crowns, at a smaller disparity than the car's own (default 0)")
    parser.add_argument("--furniture", type=float, default=0.0, metavar="P",
                        help="driving layout: the probability that a sidewalk has street furniture (rows of "
                             "bollards, railings, people: thin things in front of the street) (default 0)")
    parser.add_argument("--photos", type=float, default=0.0, metavar="P",
                        help="driving layout: the probability that a surface (not the sky) carries the detail "
                             "of a photograph (default 0)")
    parser.add_argument("--photo-dir", metavar="DIR",
                        help="with --photos: the photographs to take (every image in DIR; default: "
                             "scikit-image's bundled ones)")
    parser.add_argument("--lattices", type=float, default=0.0, metavar="P",
                        help="v2 clutter: the probability that an object is a lattice, a wheel with spokes or a "
                             "grating of bars, what lies behind showing between them (default 0)")
    parser.add_argument("--no-photometric", action="store_true",
                        help="ideal cameras: no camera model (v2) or per-view jitter (v1)")
    parser.add_argument("--overwrite", action="store_true", help="replace existing files")
    parser.set_defaults(func=run)


def parse_size(text: str) -> tuple[int, int]:
    """``"HxW"`` as ``(H, W)``; a clear error otherwise."""
    match = re.fullmatch(r"\s*(\d+)\s*[xX×]\s*(\d+)\s*", text)
    if not match:
        raise InputError(f"--size must look like HxW (e.g. 256x512), got {text!r}")
    return int(match.group(1)), int(match.group(2))


def pair_paths(out: Path, index: int) -> dict[str, Path]:
    """The four files of pair ``index`` under ``out``."""
    name = f"{index:06d}"
    return {"left": out / "left" / f"{name}.png", "right": out / "right" / f"{name}.png",
            "disp": out / "disp" / f"{name}.pfm", "occ": out / "occ" / f"{name}.png"}


def _refuse_existing(paths: list[Path]) -> None:
    existing = [p for p in paths if p.exists()]
    if existing:
        raise InputError(f"{len(existing)} output file(s) already exist (e.g. {existing[0]}); "
                         "pass --overwrite to replace them")


def run(args: argparse.Namespace) -> int:
    if args.n < 1:
        raise InputError(f"--n must be at least 1, got {args.n}")
    if args.max_disp <= 0:
        raise InputError(f"--max-disp must be positive, got {args.max_disp}")
    for flag, value, what in (("--see-through", args.see_through, "the windows of its vehicles"),
                              ("--reflections", args.reflections, "the glass and paint of its vehicles"),
                              ("--furniture", args.furniture, "the furniture of its sidewalks"),
                              ("--photos", args.photos, "photographs on its surfaces")):
        if not 0.0 <= value <= 1.0:
            raise InputError(f"{flag} must be a probability in [0, 1], got {value}")
        if value and args.layout != "driving":
            raise InputError(f"{flag} is an option of --layout driving ({what})")
    if not 0.0 <= args.lattices <= 1.0:
        raise InputError(f"--lattices must be a probability in [0, 1], got {args.lattices}")
    if args.lattices and (args.generator != "v2" or args.layout != "clutter"):
        raise InputError("--lattices is an option of --generator v2 --layout clutter (wheels and gratings among "
                         "its objects)")
    if args.photo_dir is not None:
        if not args.photos:
            raise InputError("--photo-dir needs --photos P > 0 (the probability that a surface carries a photograph)")
        try:
            photo_bank(args.photo_dir)
        except ValueError as error:
            raise InputError(f"--photo-dir: {error}") from None
    dataset = SyntheticStereo(args.n, parse_size(args.size), args.seed, args.max_disp,
                              photometric=not args.no_photometric, generator=args.generator,
                              layout=args.layout, see_through_p=args.see_through, reflection_p=args.reflections,
                              furniture_p=args.furniture, photo_p=args.photos, photo_dir=args.photo_dir,
                              lattice_p=args.lattices)
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise InputError(f"--out exists and is not a folder: {out}")
    files = [pair_paths(out, i) for i in range(args.n)]
    if not args.overwrite:
        _refuse_existing([path for pair in files for path in pair.values()] + [out / LIST_FILE])
    for folder in files[0].values():
        folder.parent.mkdir(parents=True, exist_ok=True)
    for index in tqdm(range(args.n), desc="synth", unit="pair"):
        pair, paths = dataset.pair(index), files[index]
        write_png_rgb(paths["left"], pair["left"])
        write_png_rgb(paths["right"], pair["right"])
        write_pfm(paths["disp"], pair["disparity"])
        write_png_rgb(paths["occ"], np.where(pair["occlusion"], 255, 0).astype(np.uint8))
    lines = [" ".join(p.relative_to(out).as_posix() for p in (f["left"], f["right"], f["disp"])) for f in files]
    (out / LIST_FILE).write_text("\n".join(lines) + "\n")
    print(f"wrote {args.n} pairs of {dataset.size[0]}x{dataset.size[1]} to {out}")
    return 0
