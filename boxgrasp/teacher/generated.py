"""Household objects made from a seed, at true size: a fresh set whenever a test needs objects
that no decision has looked at.

The 86 objects of the household corpus are all dealt to training, validation and
confirmation, and a confirmation split is spent once it has been run. This module makes new
objects of the same kinds (:data:`KINDS`, as many of each as :data:`COUNTS` says: the corpus's
mix, halved) with their sizes drawn from the ranges such things have — a cup 5.6–10.6 cm across,
a plate 16–27 cm, a marker 1.2–2.2 cm thick — so that every new seed is a new confirmation
set::

    boxgrasp-sim eval --objects generated-7 ...   # the set of seed 7, made on first use
    python -m boxgrasp.teacher.generated --seed 7 --out DIR   # the same files, in DIR

An object of a set is named ``generated-<seed>/<kind>_<k>`` (:func:`names`); its files are
made once per seed, on first use, under the cache (:func:`set_dir`).

Each object is written as the corpus writes its own (``../shared/objects``): a folder with
``model.urdf`` and ``collision.obj``, the object as convex parts (one ``o`` group each), which
pybullet collides as a compound and renders as they are, so what the camera sees is what the
hand touches. The parts are built convex, not decomposed: a cup's wall is a ring of thin
sectors, a plate or bowl is its profile's bands swept round in sectors, a handle is a chain of
cylinders. Mass 0.1 kg, as the corpus's; the inertia is the parts' at uniform density, about
their centre of mass. Each object stands in its natural resting pose (a cup upright, a plate
flat, a marker lying); the scene drops it at a seeded yaw.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import tempfile
from pathlib import Path

import numpy as np

#: How many objects of each kind a set holds: the household corpus's mix
#: (:data:`boxgrasp.teacher.objects.CATEGORIES`), halved and rounded up.
COUNTS = {"cup": 3, "bowl": 3, "plate": 6, "book": 3, "box": 5, "bottle": 9, "thin": 4,
          "tool": 6, "fruit": 3, "holder": 3}
#: Changes whenever the same seed would make other files (the cache keeps sets by it).
VERSION = 1
#: Mass of every object (kg), as the corpus's.
MASS = 0.1
#: Sectors round a revolved shape.
SECTORS = 32

Part = np.ndarray  # (K, 3) points whose convex hull is one part


# -- convex parts --------------------------------------------------------------------------


def _ring(radius: float, z: float, sectors: int = SECTORS, scale=(1.0, 1.0)) -> np.ndarray:
    angle = np.linspace(0, 2 * np.pi, sectors, endpoint=False)
    return np.column_stack([scale[0] * radius * np.cos(angle), scale[1] * radius * np.sin(angle),
                            np.full(sectors, z)])


def revolved_solid(profile, scale=(1.0, 1.0)) -> list[Part]:
    """A solid of revolution about z whose outline, ``profile`` ((r, z) from bottom to top),
    is convex band by band: one frustum per band (a band's two rings)."""
    profile = np.asarray(profile, float)
    return [np.vstack([_ring(r0, z0, scale=scale), _ring(r1, z1, scale=scale)])
            for (r0, z0), (r1, z1) in zip(profile[:-1], profile[1:], strict=True)]


def revolved_shell(outer, inner, sectors: int = SECTORS) -> list[Part]:
    """A shell of revolution about z (a cup's wall and floor, a bowl, a plate) between the
    ``outer`` and ``inner`` profiles ((r, z), as many points each, bottom to top): each band
    of the two profiles swept through each sector is one part, thin enough to be convex."""
    outer, inner = np.asarray(outer, float), np.asarray(inner, float)
    angles = np.linspace(0, 2 * np.pi, sectors + 1)
    parts = []
    for i in range(len(outer) - 1):
        quad = np.array([outer[i], outer[i + 1], inner[i + 1], inner[i]])
        if np.all(quad[:, 0] < 1e-9):
            continue
        for a0, a1 in zip(angles[:-1], angles[1:], strict=True):
            points = [(r * np.cos(a), r * np.sin(a), z) for a in (a0, a1) for r, z in quad]
            parts.append(np.unique(np.round(points, 9), axis=0))
    return parts


def cylinder(start, end, radius: float, sides: int = 16) -> Part:
    """A cylinder (its two end circles) from ``start`` to ``end``."""
    start, end = np.asarray(start, float), np.asarray(end, float)
    axis = (end - start) / np.linalg.norm(end - start)
    u = np.cross(axis, [1.0, 0, 0] if abs(axis[0]) < 0.9 else [0, 1.0, 0])
    u /= np.linalg.norm(u)
    v = np.cross(axis, u)
    angle = np.linspace(0, 2 * np.pi, sides, endpoint=False)
    circle = radius * (np.outer(np.cos(angle), u) + np.outer(np.sin(angle), v))
    return np.vstack([start + circle, end + circle])


def box(size, center=(0.0, 0.0, 0.0)) -> Part:
    half = np.asarray(size, float) / 2
    corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)])
    return corners * half + np.asarray(center, float)


def ellipsoid(radii, center=(0.0, 0.0, 0.0), subdivisions: int = 2) -> Part:
    import trimesh

    sphere = trimesh.creation.icosphere(subdivisions=subdivisions)
    return np.asarray(sphere.vertices) * np.asarray(radii, float) + np.asarray(center, float)


def handle(x: float, z: float, height: float, reach: float, radius: float,
           pieces: int = 7) -> list[Part]:
    """A mug's or pitcher's handle on the side ``x`` (the wall's outer radius), centred at
    height ``z``: a half ellipse ``height`` tall reaching ``reach`` out, as ``pieces``
    cylinders, its ends sunk into the wall."""
    angle = np.linspace(-np.pi / 2, np.pi / 2, pieces + 1)
    points = np.column_stack([x - radius + (reach + radius) * np.cos(angle), np.zeros_like(angle),
                              z + height / 2 * np.sin(angle)])
    return [cylinder(a, b, radius) for a, b in zip(points[:-1], points[1:], strict=True)]


# -- kinds ---------------------------------------------------------------------------------


def _cup(rng, *, radius=(0.028, 0.045), height=(0.075, 0.12), flare=(0.0, 0.008),
         wall=(0.0025, 0.004)) -> list[Part]:
    r, h = rng.uniform(*radius), rng.uniform(*height)
    top, w, floor = r + rng.uniform(*flare), rng.uniform(*wall), 0.006
    bands = np.linspace(0, 1, 5)
    outer = [(0.0, 0.0), *[(r + (top - r) * t, h * t) for t in bands]]
    inner = [(0.0, floor), *[(r - w + (top - r) * t, floor + (h - floor) * t) for t in bands]]
    return revolved_shell(outer, inner)


def cup(rng) -> list[Part]:
    """A drinking cup: a tapered open cylinder, 5.6–9 cm across at the foot, 7.5–12 cm tall."""
    return _cup(rng)


def mug(rng) -> list[Part]:
    """A mug: a straight cup 7–9 cm across with a handle."""
    r, h = rng.uniform(0.035, 0.045), rng.uniform(0.08, 0.105)
    parts = _cup(np.random.default_rng(rng.integers(2**32)), radius=(r, r), height=(h, h),
                 flare=(0, 0))
    return parts + handle(r, h / 2, rng.uniform(0.5, 0.7) * h, rng.uniform(0.018, 0.028),
                          rng.uniform(0.005, 0.007))


def _dish(rng, radius, height, floor_share, thickness) -> list[Part]:
    """A plate or bowl: a flat floor out to ``floor_share`` of the radius, then a wall curving
    up to the rim, ``thickness`` thick."""
    r, h, t = rng.uniform(*radius), rng.uniform(*height), rng.uniform(*thickness)
    f = rng.uniform(*floor_share) * r
    s = np.linspace(0, 1, 7)[1:]
    curve = [(f + (r - f) * np.sin(a * np.pi / 2), h * (1 - np.cos(a * np.pi / 2))) for a in s]
    outer = [(0.0, 0.0), (f, 0.0), *curve]
    inner = [(0.0, t), (f - t / 2, t), *[(x - t, max(z, t) + t * (1 - a))
                                         for (x, z), a in zip(curve, s, strict=True)]]
    return revolved_shell(outer, inner)


def bowl(rng) -> list[Part]:
    """A bowl: 11–18 cm across, 5–8 cm deep."""
    return _dish(rng, (0.055, 0.09), (0.05, 0.08), (0.3, 0.45), (0.003, 0.005))


def plate(rng) -> list[Part]:
    """A dinner, side or soup plate: 16–27 cm across, 1.6–3.5 cm high."""
    return _dish(rng, (0.08, 0.135), (0.016, 0.035), (0.55, 0.75), (0.003, 0.006))


def book(rng) -> list[Part]:
    """A book lying flat: 13–24 × 10–17 cm, 1.2–4 cm thick."""
    return [box((rng.uniform(0.13, 0.24), rng.uniform(0.10, 0.17), rng.uniform(0.012, 0.04)),
                (0, 0, 0))]


def carton(rng) -> list[Part]:
    """A tea, sugar or soap box in one of its resting poses (lying flat, standing, on its
    side): sides 2.5–20 cm."""
    a, b, c = np.sort([rng.uniform(0.025, 0.07), rng.uniform(0.05, 0.12),
                       rng.uniform(0.07, 0.2)])
    pose = rng.choice(3, p=[0.4, 0.4, 0.2])
    return [box([(c, b, a), (a, b, c), (c, a, b)][pose])]


def bottle(rng) -> list[Part]:
    """A bottle, standing: a round or flattened body 4.5–8 cm across, 9–20 cm tall, a shoulder
    and a neck; or lying on its side (a glue stick, a chip can, a tube)."""
    r, h = rng.uniform(0.022, 0.04), rng.uniform(0.09, 0.17)
    neck, neck_h = rng.uniform(0.009, 0.016), rng.uniform(0.015, 0.04)
    shoulder = rng.uniform(0.01, 0.035)
    flat = (1.0, rng.uniform(0.55, 1.0)) if rng.uniform() < 0.4 else (1.0, 1.0)
    profile = [(r, 0.0), (r, h), (neck + 0.35 * (r - neck), h + 0.7 * shoulder),
               (neck, h + shoulder), (neck, h + shoulder + neck_h)]
    parts = revolved_solid(profile, scale=flat)
    if rng.uniform() < 0.3:  # lying
        parts = [p[:, [2, 1, 0]] for p in parts]
    return parts


def thin(rng) -> list[Part]:
    """A marker or a spoon lying on the table: 12–18 cm long (a marker's cap and a spoon's
    bowl beyond), a marker 1.2–2.2 cm thick, a spoon's bowl 3–4.5 cm wide."""
    length = rng.uniform(0.12, 0.18)
    if rng.uniform() < 0.5:
        r = rng.uniform(0.006, 0.011)
        return [cylinder((-length / 2, 0, 0), (length / 2, 0, 0), r),
                cylinder((length / 2, 0, 0), (length / 2 + 0.012, 0, 0), 0.7 * r)]
    width = rng.uniform(0.03, 0.045)
    return [box((length, rng.uniform(0.01, 0.016), 0.004), (0, 0, 0)),
            ellipsoid((0.7 * width, width / 2, 0.008), (length / 2 + 0.6 * width, 0, 0.004))]


def tool(rng) -> list[Part]:
    """A screwdriver, a hammer or a stapler, lying: handles 2.2–3.4 cm thick, 20–33 cm
    long."""
    kind = int(rng.integers(3))
    if kind == 0:  # screwdriver
        r, grip = rng.uniform(0.011, 0.017), rng.uniform(0.08, 0.11)
        shaft = rng.uniform(0.08, 0.14)
        return [cylinder((0, 0, 0), (grip, 0, 0), r),
                cylinder((grip, 0, 0), (grip + shaft, 0, 0), 0.003)]
    if kind == 1:  # hammer, its handle and head
        length, w = rng.uniform(0.2, 0.33), rng.uniform(0.022, 0.032)
        head = (rng.uniform(0.025, 0.035), rng.uniform(0.09, 0.13), rng.uniform(0.025, 0.035))
        return [box((length, w, 0.7 * w), (0, 0, 0)),
                box(head, (length / 2 + head[0] / 2, 0, 0))]
    return [box((rng.uniform(0.12, 0.17), rng.uniform(0.03, 0.045), rng.uniform(0.035, 0.06)))]


def fruit(rng) -> list[Part]:
    """An apple, a lemon, a peach: 5–9 cm, a little out of round."""
    r = rng.uniform(0.025, 0.045)
    return [ellipsoid((r * rng.uniform(0.9, 1.1), r * rng.uniform(0.9, 1.1),
                       r * rng.uniform(0.85, 1.05)))]


def holder(rng) -> list[Part]:
    """A pen cup (8–11 cm across) or a pitcher with a handle (10–15 cm across)."""
    if rng.uniform() < 0.5:
        return _cup(rng, radius=(0.04, 0.055), height=(0.09, 0.12), flare=(0, 0.003))
    r, h = rng.uniform(0.05, 0.075), rng.uniform(0.15, 0.21)
    parts = _cup(np.random.default_rng(rng.integers(2**32)), radius=(r, r), height=(h, h),
                 flare=(0, 0))
    return parts + handle(r, 0.55 * h, 0.55 * h, rng.uniform(0.025, 0.035), 0.008)


#: Each kind's makers; an object of a kind is made by one of them (drawn from the seed).
KINDS = {"cup": (cup, mug), "bowl": (bowl,), "plate": (plate,), "book": (book,),
         "box": (carton,), "bottle": (bottle,), "thin": (thin,), "tool": (tool,),
         "fruit": (fruit,), "holder": (holder,)}


# -- files ---------------------------------------------------------------------------------


def hulls(parts: list[Part]):
    """Each part's convex hull as a trimesh (outward faces)."""
    import trimesh

    return [trimesh.convex.convex_hull(p) for p in parts]


def write_object(parts: list[Part], folder: Path, name: str) -> dict:
    """``folder/model.urdf`` and ``folder/collision.obj`` for the object made of ``parts``,
    its frame at its centre of mass (the corpus's inertial origin); returns its facts (size
    in metres, parts)."""
    import trimesh

    from boxgrasp.teacher.render import parts_obj

    meshes = hulls(parts)
    whole = trimesh.util.concatenate(meshes)
    shift = -whole.center_mass  # the link's frame at the centre of mass, as the corpus's
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "collision.obj").write_text(parts_obj(
        [(m.vertices + shift, m.faces) for m in meshes],
        f"{name}: made by boxgrasp.teacher.generated"))
    whole.apply_translation(shift)
    whole.density = MASS / whole.volume
    inertia = whole.moment_inertia
    com = np.round(whole.center_mass, 6) + 0.0  # zero, to rounding
    (folder / "model.urdf").write_text(URDF.format(
        name=name, mass=MASS, com=" ".join(f"{v:.6f}" for v in com),
        ixx=inertia[0, 0], iyy=inertia[1, 1], izz=inertia[2, 2], ixy=inertia[0, 1],
        ixz=inertia[0, 2], iyz=inertia[1, 2]))
    return {"size": np.round(whole.extents, 4).tolist(), "parts": len(meshes)}


URDF = """<?xml version="1.0" ?>
<robot name="{name}">
  <link name="baseLink">
    <contact>
      <lateral_friction value="0.3"/>
      <rolling_friction value="0.0"/>
    </contact>
    <inertial>
      <origin rpy="0 0 0" xyz="{com}"/>
      <mass value="{mass}"/>
      <inertia ixx="{ixx:.3e}" ixy="{ixy:.3e}" ixz="{ixz:.3e}" iyy="{iyy:.3e}" iyz="{iyz:.3e}"
               izz="{izz:.3e}"/>
    </inertial>
    <visual>
      <geometry><mesh filename="collision.obj" scale="1 1 1"/></geometry>
      <material name="white"><color rgba="1 1 1 1"/></material>
    </visual>
    <collision>
      <geometry><mesh filename="collision.obj" scale="1 1 1"/></geometry>
    </collision>
  </link>
</robot>
"""


def make_set(seed: int, out: Path, counts: dict[str, int] | None = None) -> dict:
    """The set of ``seed``: ``counts`` objects of each kind (:data:`COUNTS`) written under
    ``out`` as ``<kind>_<k>/``, and ``out/objects.json`` listing each object's kind, maker,
    size and parts. The same seed makes the same files."""
    counts = COUNTS if counts is None else counts
    rng = np.random.default_rng(seed)
    listed = {}
    for kind, count in counts.items():
        for k in range(count):
            makers = KINDS[kind]
            maker = makers[int(rng.integers(len(makers)))]
            name = f"{kind}_{k}"
            parts = maker(np.random.default_rng(rng.integers(2**63)))
            listed[name] = {"kind": kind, "maker": maker.__name__,
                            **write_object(parts, out / name, name)}
    (out / "objects.json").write_text(json.dumps({"seed": seed, "objects": listed}, indent=1)
                                      + "\n")
    return listed


NAME = re.compile(r"generated-(\d+)(?:/(\w+))?$")


def names(seed: int) -> list[str]:
    """The objects of the set of ``seed``, by name (``generated-<seed>/<kind>_<k>``)."""
    return [f"generated-{seed}/{kind}_{k}" for kind, count in COUNTS.items()
            for k in range(count)]


def set_dir(seed: int) -> Path:
    """The folder of the set of ``seed`` in the cache
    (:func:`boxgrasp.teacher.render.cache_dir`), made on first use: written whole in a
    temporary folder and renamed, so that workers asking at once never read half a set."""
    from boxgrasp.teacher.render import cache_dir

    out = cache_dir() / "generated" / f"v{VERSION}-{seed}"
    if not (out / "objects.json").exists():
        out.parent.mkdir(parents=True, exist_ok=True)
        work = Path(tempfile.mkdtemp(dir=out.parent, prefix=f".{seed}-"))
        make_set(seed, work)
        try:
            os.rename(work, out)
        except OSError:  # another process made it first: the same files
            shutil.rmtree(work, ignore_errors=True)
    return out


def urdf(name: str) -> Path | None:
    """The URDF of a generated object's ``name``; None for any other name."""
    match = NAME.match(name)
    if not match or not match.group(2):
        return None
    return set_dir(int(match.group(1))) / match.group(2) / "model.urdf"


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seed", type=int, required=True)
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args(argv)
    listed = make_set(args.seed, args.out)
    for name, facts in listed.items():
        size = " × ".join(f"{100 * v:.1f}" for v in facts["size"])
        print(f"{name:10s} {facts['maker']:8s} {size} cm, {facts['parts']} parts")


if __name__ == "__main__":
    main()
