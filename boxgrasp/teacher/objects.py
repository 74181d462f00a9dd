"""The objects of the teacher and the simulated-hand client, every one at its true size, and
how they are split.

* **Household** (``household/<name>``): 86 everyday objects — cups, bowls, plates, books,
  boxes, bottles, markers, tools, fruit — as pybullet URDFs in metres, a copy of the shared
  corpus ``../shared/objects`` kept in the package (``boxgrasp/teacher/household``, MIT
  license beside it) so that the simulated-hand client and CI need nothing outside the
  project; ``BOXGRASP_HOUSEHOLD`` names another folder of the same layout.
* **The catalogue** of the first teacher: procedural primitives and compositions
  (:data:`~boxgrasp.teacher.render.PRIMITIVES`), pybullet_data's ``random_urdfs`` (``random/NNN``,
  as their files give them) and the duck, mug and teddy meshes.
* Any other URDF by its path, or every URDF in a folder.

**Splits**, by object and written down (``household/splits.json``, which
:func:`household_splits` reproduces): the household objects are grouped into families —
copies of one mesh (the six books are two meshes, the four cups two) and numbered variants
(``round_plate_1`` … ``_4``) — and, kind by kind (:data:`CATEGORIES`: cups, plates, tools, …),
whole families go to ``training``, ``validation`` or ``confirmation`` by a seeded shuffle, so
that no mesh is on both sides and every split holds every kind it can. No training, stopping
or tuning decision looks at the confirmation split; it is for a test written down in advance
(issue 4's recipe). The catalogue keeps its own split: ``random_urdfs`` whose number ends in 0
are held out (up to 200: ``validation``; 210–990: ``confirmation``); those numbered 101–499
that do not end in 0 (``random-more``) are more training shapes.
"""

from __future__ import annotations

import functools
import json
import os
import re
from collections import defaultdict
from pathlib import Path

#: The packaged copy of the household corpus.
HOUSEHOLD = Path(__file__).resolve().parent / "household"
#: The seed of the household split (see :func:`household_splits`).
SPLIT_SEED = 14
#: The shares of household objects in each split, in the order families are dealt to them.
SPLIT_SHARES = {"training": 0.45, "validation": 0.2, "confirmation": 0.35}
SPLITS = tuple(SPLIT_SHARES)


def household_dir() -> Path:
    """The household corpus: ``BOXGRASP_HOUSEHOLD``, else the packaged copy."""
    return Path(os.environ.get("BOXGRASP_HOUSEHOLD", HOUSEHOLD))


def household() -> list[str]:
    """Every household object, as ``household/<name>``."""
    root = household_dir()
    return [f"household/{p.parent.name}" for p in sorted(root.glob("*/model.urdf"))]


def families(names: list[str]) -> list[list[str]]:
    """``names`` grouped so that a split never holds part of a family: numbered variants of
    one name (``book_1`` … ``book_6``) and copies of one mesh (the same vertex count and box,
    to 5 mm: ``blue_cup`` and ``yellow_cup``) are one family."""
    import trimesh

    parent = {n: n for n in names}

    def find(n: str) -> str:
        while parent[n] != n:
            n = parent[n]
        return n

    def join(a: str, b: str) -> None:
        parent[find(a)] = find(b)

    by_key = defaultdict(list)
    for name in names:
        stem = re.sub(r"_\d+$", "", name.split("/")[-1])
        mesh = trimesh.load(urdf_path(name).parent / "collision.obj", force="mesh",
                            process=False)
        size = tuple(sorted(round(float(e) * 200) for e in mesh.extents))
        by_key[("stem", stem)].append(name)
        by_key[("mesh", len(mesh.vertices), size)].append(name)
    for group in by_key.values():
        for other in group[1:]:
            join(group[0], other)
    out = defaultdict(list)
    for name in names:
        out[find(name)].append(name)
    return sorted(out.values())


#: The household objects by kind, written down before any split or result (the split deals
#: each kind's families separately, so that every split holds cups, plates, tools, …).
CATEGORIES = {
    "cup": "blue_cup green_cup mug orange_cup yellow_cup",
    "bowl": "bowl doraemon_bowl green_bowl soap_dish yellow_bowl",
    "plate": "blue_plate doraemon_plate grey_plate plate round_plate_1 round_plate_2 "
             "round_plate_3 round_plate_4 square_plate_1 square_plate_2 square_plate_3 "
             "square_plate_4",
    "book": "book_1 book_2 book_3 book_4 book_5 book_6",
    "box": "blue_tea_box clear_box clear_box_1 clear_box_2 lipton_tea orion_pie pink_tea_box "
           "pudding_box soap sugar_box",
    "bottle": "bleach_cleanser blue_moon cleanser conditioner correction_fluid glue_1 glue_2 "
              "magic_clean potato_chip_1 potato_chip_2 potato_chip_3 repellent shampoo suger_1 "
              "suger_2 suger_3 toothpaste_1",
    "thin": "black_marker blue_marker fork knife large_marker red_marker small_marker spoon",
    "tool": "extra_large_clamp flat_screwdriver large_clamp mini_claw_hammer_1 "
            "phillips_screwdriver poker_1 remote_controller_1 remote_controller_2 small_clamp "
            "stapler_1 stapler_2 two_color_hammer",
    "fruit": "plastic_apple plastic_lemon plastic_orange plastic_peach plastic_plum",
    "holder": "book_holder_1 book_holder_2 book_holder_3 pen_container_1 pitcher plate_holder",
}


def category(name: str) -> str:
    """The kind of a household object (:data:`CATEGORIES`)."""
    short = name.split("/")[-1]
    return next(kind for kind, names in CATEGORIES.items() if short in names.split())


def household_splits(seed: int = SPLIT_SEED) -> dict[str, list[str]]:
    """The household objects by split: kind by kind (:data:`CATEGORIES`), its families
    (:func:`families`) in a seeded shuffle, each dealt whole to the split that holds the
    fewest of that kind for its share (:data:`SPLIT_SHARES`), ties to the one furthest below
    its share of all objects dealt so far."""
    import numpy as np

    rng = np.random.default_rng(seed)
    splits: dict[str, list[str]] = {name: [] for name in SPLITS}
    by_kind = defaultdict(list)
    for group in families(household()):
        by_kind[category(group[0])].append(group)
    for kind in CATEGORIES:
        groups = by_kind[kind]
        held = dict.fromkeys(SPLITS, 0)
        for index in rng.permutation(len(groups)):
            total = sum(len(v) for v in splits.values())
            name = min(SPLITS, key=lambda s: (held[s] / SPLIT_SHARES[s],
                                              len(splits[s]) - SPLIT_SHARES[s] * total,
                                              SPLITS.index(s)))
            held[name] += len(groups[index])
            splits[name].extend(groups[index])
    return {name: sorted(v) for name, v in splits.items()}


@functools.cache
def written_splits() -> dict[str, list[str]]:
    """The household split as committed (``household/splits.json``)."""
    return json.loads((HOUSEHOLD / "splits.json").read_text())


def catalogue(random_objects: int = 100, validation_to: int = 200) -> list[str]:
    """The first teacher's objects: the procedural primitives and compositions, the first
    ``random_objects`` random_urdfs (those ending in 0 are the validation split, which goes on
    to ``validation_to``: the simulated-hand client's validation objects), the duck, the mug
    and the teddy."""
    from boxgrasp.teacher.render import PRIMITIVES

    randoms = [f"random/{i:03d}" for i in range(1, random_objects + 1)]
    more = [f"random/{i:03d}" for i in range(random_objects + 10 - random_objects % 10,
                                            validation_to + 1, 10)]
    return [*PRIMITIVES, *randoms, *more, "duck", "mug", "teddy"]


def more_random(first: int = 101, last: int = 499) -> list[str]:
    """Training shapes beyond the catalogue's: the random_urdfs numbered ``first`` to
    ``last`` that are in no held-out split (not ending in 0; 360 objects by default)."""
    return [f"random/{i:03d}" for i in range(first, last + 1) if i % 10]


def confirmation() -> list[str]:
    """The held-out random_urdfs objects beyond the catalogue's (210, 220, …, 990: 79
    objects): no model was trained, stopped or chosen on them."""
    return [f"random/{i:03d}" for i in range(210, 1000, 10)]


def is_validation(name: str) -> bool:
    """Held out of training: random_urdfs objects whose number ends in 0, and the household
    objects of the validation and confirmation splits."""
    if name.startswith("household/"):
        return name not in set(written_splits()["training"])
    return name.startswith("random/") and name.endswith("0")


#: The simulated-hand client's validation objects of the catalogue.
SIM_VALIDATION = [*(f"random/{i:03d}" for i in range(10, 201, 10)), "duck", "mug"]


def groups() -> dict[str, list[str]]:
    """The named groups ``--objects`` takes."""
    everything = catalogue()
    split = written_splits()
    return {
        "all": everything,
        "training": [o for o in everything if not is_validation(o)],
        "validation": [o for o in everything if is_validation(o)],
        "confirmation": confirmation(),
        "random-more": more_random(),
        "sim-validation": SIM_VALIDATION,
        "household": household(),
        **{f"household-{name}": split[name] for name in SPLITS},
    }


def resolve(spec: str) -> list[str]:
    """The objects a comma-separated ``spec`` names: object names (``household/blue_cup``,
    ``random/010``, ``duck``, ``block``, ``generated-7/cup_0``), group names (:func:`groups`),
    a generated set (``generated-<seed>``: :mod:`boxgrasp.teacher.generated`), URDF files, or
    folders (every URDF below them; both found from the working directory, given as absolute
    paths), in order, each once."""
    from boxgrasp.teacher import generated

    named = groups()
    out: list[str] = []
    for item in filter(None, (s.strip() for s in spec.split(","))):
        if item in named:
            out.extend(named[item])
        elif (match := generated.NAME.match(item)) and not match.group(2):
            out.extend(generated.names(int(match.group(1))))
        elif os.path.isdir(item):  # absolute: a scene finds relative paths in pybullet_data
            out.extend(str(p) for p in sorted(Path(item).resolve().rglob("*.urdf")))
        elif item.endswith(".urdf") and os.path.isfile(item):
            out.append(str(Path(item).resolve()))
        else:
            out.append(item)
    return list(dict.fromkeys(out))


def urdf_path(name: str) -> Path | None:
    """The URDF of a named object (``household/<name>``, ``random/NNN``, a ``.urdf`` path,
    ``generated-<seed>/<name>``, made on first use); None for the procedural and mesh
    objects, which are built, not loaded."""
    if name.startswith("household/"):
        return household_dir() / name.split("/", 1)[1] / "model.urdf"
    if name.startswith("random/"):
        from boxgrasp.teacher.clouds import data_path

        number = name.split("/")[1]
        return Path(data_path()) / "random_urdfs" / number / f"{number}.urdf"
    if name.endswith(".urdf"):
        return Path(name)
    if name.startswith("generated-"):
        from boxgrasp.teacher.generated import urdf

        return urdf(name)
    return None
