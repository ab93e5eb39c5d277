"""The 3D arm's geometry cache: what is read back is what was parsed, and a bad file or a
read-only folder only costs a parse (``teleop/recording/visual_cache.py``)."""

from __future__ import annotations

import numpy as np
import pytest

from teleop.recording import visual_cache as vc


def parts() -> list[vc.VisualPart]:
    rng = np.random.default_rng(3)
    mesh = vc.VisualPart("right_wrist", 7, rng.normal(size=(4, 4)), "mesh",
                         np.array([10, 20, 30, 255], np.uint8),
                         rng.normal(size=(5, 3)).astype(np.float32),
                         np.array([[0, 1, 2], [2, 3, 4]], np.uint32), np.zeros(0))  # fmt: skip
    box = vc.VisualPart("pedestal", 0, np.eye(4), "box", np.array([1, 2, 3, 4], np.uint8),
                        np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint32),
                        np.array([0.1, 0.2, 0.3]))  # fmt: skip
    return [mesh, box]


def same(a: list[vc.VisualPart], b: list[vc.VisualPart]) -> bool:
    fields = ("placement", "color", "vertices", "triangles", "size")
    return len(a) == len(b) and all(
        (x.name, x.parent_joint, x.kind) == (y.name, y.parent_joint, y.kind)
        and all(np.array_equal(getattr(x, f), getattr(y, f)) for f in fields)
        and all(getattr(x, f).dtype == getattr(y, f).dtype for f in fields)
        for x, y in zip(a, b, strict=True)
    )


def test_saved_parts_read_back_bit_for_bit(tmp_path):
    vc.save_parts(tmp_path / "p.npz", parts())
    assert same(vc.load_parts(tmp_path / "p.npz"), parts())
    assert [p.name for p in tmp_path.iterdir()] == ["p.npz"]  # no temporary file left


def test_the_folder_follows_the_environment(tmp_path):
    assert vc.cache_dir({"TELEOP_CACHE_DIR": str(tmp_path)}) == tmp_path
    assert vc.cache_dir({"XDG_CACHE_HOME": str(tmp_path)}) == tmp_path / "teleop"
    assert vc.cache_dir({}).parts[-2:] == (".cache", "teleop")


def test_the_key_changes_with_the_urdf():
    assert vc.cache_key("<robot/>") == vc.cache_key("<robot/>") != vc.cache_key("<robot />")


@pytest.mark.parametrize("damage", ["truncated", "foreign"])
def test_a_damaged_file_is_parsed_again_and_replaced(tmp_path, monkeypatch, damage):
    monkeypatch.setenv("TELEOP_CACHE_DIR", str(tmp_path))
    urdf = tmp_path / "arm.urdf"
    urdf.write_text("<robot/>")
    path = tmp_path / f"baxter-visual-{vc.cache_key('<robot/>')}.npz"
    vc.save_parts(path, parts())
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2] if damage == "truncated" else b"not a zip file")
    calls = []
    monkeypatch.setattr(vc, "parse_parts", lambda *a: calls.append(a) or parts())
    assert same(vc.visual_parts(None, urdf, tmp_path), parts()) and len(calls) == 1
    assert same(vc.visual_parts(None, urdf, tmp_path), parts()) and len(calls) == 1  # cached


def test_a_folder_that_cannot_be_written_only_costs_the_parse(tmp_path, monkeypatch):
    blocker = tmp_path / "file"
    blocker.write_text("")
    monkeypatch.setenv("TELEOP_CACHE_DIR", str(blocker / "cache"))  # under a file: unwritable
    urdf = tmp_path / "arm.urdf"
    urdf.write_text("<robot/>")
    monkeypatch.setattr(vc, "parse_parts", lambda *a: parts())
    assert same(vc.visual_parts(None, urdf, tmp_path), parts())


def test_the_baxter_parts_read_back_as_parsed(arm, tmp_path):
    from teleop.robot.urdf import package_share_dir

    parsed = vc.parse_parts(arm.full_model, arm.urdf_path, package_share_dir())
    assert len(parsed) > 30 and {p.kind for p in parsed} >= {"mesh", "box"}
    vc.save_parts(tmp_path / "b.npz", parsed)
    assert same(vc.load_parts(tmp_path / "b.npz"), parsed)
