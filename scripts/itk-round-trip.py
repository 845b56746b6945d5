#!/usr/bin/env python3
"""The ITK round trip of vkdeform's export (issue 20), run by CI.

For two volumes written by SimpleITK itself — a NIfTI with an oblique orientation and a MetaImage
with anisotropic spacing and a rotated frame, both a textured ball — it runs several grabs with
`vkdeform run --export`, then, with SimpleITK only:

  1. reads `transform.nii.gz` and `transform.mha` as DisplacementFieldTransforms and resamples the
     ORIGINAL volume through each onto `deformed.nii.gz`'s grid (linear interpolation);
  2. checks the result against vkdeform's `deformed.nii.gz`: PSNR >= 60 dB (peak: the original's
     range), and that `deformed.nii.gz` sits where the original sat (same origin, spacing and
     direction to 1e-4);
  3. checks that the test can fail: the undeformed volume, and the forward field applied as if it
     were the pull-back (the mistake the old export invited), must both score below 45 dB.

Usage: scripts/itk-round-trip.py [--bin target/debug/vkdeform] [--work DIR]
Needs: python3 -m pip install SimpleITK numpy
"""

import argparse
import math
import os
import subprocess
import sys
import tempfile

try:
    import numpy as np
    import SimpleITK as sitk
except ImportError as e:
    print(f"itk-round-trip.py: {e}; install with `python3 -m pip install SimpleITK numpy`", file=sys.stderr)
    sys.exit(2)

MIN_DB = 60.0
MAX_WRONG_DB = 45.0


def textured_ball(size):
    """A ball of soft tissue with a texture inside (so that any misplacement shows), in air."""
    nz, ny, nx = size[2], size[1], size[0]
    z, y, x = np.meshgrid(
        np.linspace(-1, 1, nz), np.linspace(-1, 1, ny), np.linspace(-1, 1, nx), indexing="ij"
    )
    r = np.sqrt(x * x + y * y + z * z)
    texture = 60.0 * np.sin(7.0 * x) * np.cos(5.0 * y) * np.sin(6.0 * z + 0.5)
    inside = np.clip((0.8 - r) * 20.0, 0.0, 1.0)
    return (inside * (200.0 + texture)).astype(np.float32)


def rotation(ax, ay, az):
    ax, ay, az = (math.radians(a) for a in (ax, ay, az))
    rx = np.array([[1, 0, 0], [0, math.cos(ax), -math.sin(ax)], [0, math.sin(ax), math.cos(ax)]])
    ry = np.array([[math.cos(ay), 0, math.sin(ay)], [0, 1, 0], [-math.sin(ay), 0, math.cos(ay)]])
    rz = np.array([[math.cos(az), -math.sin(az), 0], [math.sin(az), math.cos(az), 0], [0, 0, 1]])
    return rz @ ry @ rx


def write_volume(path, size, spacing, origin, direction):
    img = sitk.GetImageFromArray(textured_ball(size))
    img.SetSpacing(spacing)
    img.SetOrigin(origin)
    img.SetDirection(tuple(float(v) for v in direction.flatten()))
    sitk.WriteImage(img, path)
    return img


SCENE = """# ITK round trip: a textured ball, several grabs (one held).
[volume]
source = "{source}"

[grid]
dims = [{g}, {g}, {g}]

[[material]]
name = "everything"
range = [-10000, 10000]
amin = 0.6
amax = 1.6
shear = 0.3

[[interaction]]
kind = "grab"
at = [0.35, 0.5, 0.5]
move = [0.1, 0.03, 0.0]
hold = true

[[interaction]]
kind = "grab"
at = [0.65, 0.45, 0.55]
move = [-0.05, 0.08, 0.03]

[[interaction]]
kind = "grab"
at = [0.5, 0.7, 0.4]
move = [0.0, -0.06, 0.08]

[pipeline]
max_passes = 2000
"""


def psnr(a, b, peak):
    mse = float(np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2))
    return math.inf if mse == 0.0 else 10.0 * math.log10(peak * peak / mse)


def displacement_transform(path):
    field = sitk.Cast(sitk.ReadImage(path), sitk.sitkVectorFloat64)
    return sitk.DisplacementFieldTransform(field)


def resample(original, reference, transform):
    return sitk.Resample(original, reference, transform, sitk.sitkLinear, 0.0, sitk.sitkFloat32)


def check_case(name, binary, work, source_name, size, spacing, origin, direction, grid, storage="dense"):
    d = os.path.join(work, name)
    os.makedirs(d, exist_ok=True)
    src = os.path.join(d, source_name)
    original = write_volume(src, size, spacing, origin, direction)
    scene = os.path.join(d, "scene.toml")
    with open(scene, "w") as f:
        f.write(SCENE.format(source=source_name, g=grid))
    out = os.path.join(d, "out")
    r = subprocess.run([binary, "--storage", storage, "run", scene, "--export", out], capture_output=True, text=True)
    if r.returncode != 0:
        print(r.stdout, r.stderr, sep="\n")
        raise SystemExit(f"{name}: vkdeform run failed with exit {r.returncode}")
    original = sitk.Cast(sitk.ReadImage(src), sitk.sitkFloat32)
    deformed = sitk.ReadImage(os.path.join(out, "deformed.nii.gz"), sitk.sitkFloat32)
    failures = []
    for what, a, b in [
        ("origin", original.GetOrigin(), deformed.GetOrigin()),
        ("spacing", original.GetSpacing(), deformed.GetSpacing()),
        ("direction", original.GetDirection(), deformed.GetDirection()),
    ]:
        worst = max(abs(x - y) for x, y in zip(a, b))
        print(f"{name}: deformed.nii.gz {what} differs from the original's by {worst:.2e}")
        if worst > 1e-4:
            failures.append(f"deformed.nii.gz {what} {b} is not the original's {a}")
    want = sitk.GetArrayFromImage(deformed)
    orig = sitk.GetArrayFromImage(original)
    peak = float(orig.max() - orig.min())
    scores = {}
    for f in ["transform.nii.gz", "transform.mha"]:
        got = sitk.GetArrayFromImage(resample(original, deformed, displacement_transform(os.path.join(out, f))))
        scores[f] = psnr(got, want, peak)
    undeformed = psnr(orig, want, peak)
    fwd = sitk.GetArrayFromImage(
        resample(original, deformed, displacement_transform(os.path.join(out, "forward_displacement.nii.gz")))
    )
    forward_as_pullback = psnr(fwd, want, peak)
    for f, db in scores.items():
        print(f"{name}: original resampled through {f} against deformed.nii.gz: {db:.1f} dB (need >= {MIN_DB})")
        if not db >= MIN_DB:
            failures.append(f"{f}: {db:.1f} dB < {MIN_DB} dB")
    print(f"{name}: undeformed original against deformed.nii.gz: {undeformed:.1f} dB (must be < {MAX_WRONG_DB})")
    print(
        f"{name}: forward field applied as a pull-back: {forward_as_pullback:.1f} dB (must be < {MAX_WRONG_DB})"
    )
    if not undeformed < MAX_WRONG_DB:
        failures.append(f"the grabs barely deformed the volume ({undeformed:.1f} dB): the check could not fail")
    if not forward_as_pullback < MAX_WRONG_DB:
        failures.append(f"the forward field scores {forward_as_pullback:.1f} dB: the check cannot tell them apart")
    return failures


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bin", default="target/debug/vkdeform")
    ap.add_argument("--work", default=None)
    a = ap.parse_args()
    binary = os.path.abspath(a.bin)
    if not os.access(binary, os.X_OK):
        print(f"itk-round-trip.py: no vkdeform binary at {binary}", file=sys.stderr)
        return 2
    work = a.work or tempfile.mkdtemp(prefix="vkdeform-itk-")
    print(f"SimpleITK {sitk.Version_VersionString()}; work folder {work}")
    failures = []
    oblique = dict(
        source_name="ball.nii.gz",
        size=(40, 44, 36),
        spacing=(1.0, 0.9, 1.2),
        origin=(-21.5, 14.0, -30.25),
        direction=rotation(25.0, -15.0, 35.0),
        grid=24,
    )
    failures += check_case("oblique-nifti", binary, work, **oblique)
    # The same with bricked grids: the inverse's non-resident bricks read as identity.
    failures += check_case("oblique-nifti-bricked", binary, work, storage="bricked", **oblique)
    # A left-handed rotated frame too: the MetaImage case checks TransformMatrix's order.
    failures += check_case(
        "anisotropic-mha",
        binary,
        work,
        "ball.mha",
        (48, 40, 24),
        (0.7, 0.9, 1.6),
        (12.0, -8.5, 40.0),
        rotation(0.0, 10.0, -20.0) @ np.diag([1.0, 1.0, -1.0]),
        24,
    )
    if failures:
        print("FAILED:\n  " + "\n  ".join(failures))
        return 1
    print("the ITK round trip passed")
    return 0


if __name__ == "__main__":
    sys.exit(main())
