"""The package data a non-editable install needs: the arm, the heart mesh and its generator, every shipped
scene, inside the wheel (so `pip install .` runs the shipped scenes from any folder)."""

import subprocess
import sys
import zipfile

from usvs.resources import PACKAGE_ROOT, shipped_scenes


def test_the_wheel_holds_the_models_and_every_shipped_scene(tmp_path):
    repo = PACKAGE_ROOT.parent
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w",
                    str(tmp_path), str(repo)], check=True, timeout=300, cwd=tmp_path)
    (wheel,) = tmp_path.glob("usvs-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    expected = {"usvs/models/arm.xml", "usvs/models/heart.ply", "usvs/models/make_heart.py"}
    expected |= {path.relative_to(repo).as_posix() for path in shipped_scenes()}
    assert len(expected) > 10
    assert expected <= names, sorted(expected - names)
