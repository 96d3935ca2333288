"""fmus/build.py: the build folder only ever holds completed FMUs."""
import pytest

from fmus import build


def test_a_build_that_fails_leaves_no_fmu_behind(tmp_path, monkeypatch):
    # the model description cannot be completed (a unit without a definition): before, pythonfmu's
    # raw FMU stayed in the folder, newer than the sources, and ensure_fmus took it for built
    monkeypatch.setattr(build, "UNITS", {k: v for k, v in build.UNITS.items() if k != "Hz"})
    with pytest.raises(ValueError, match="units without a definition in fmus/build.py UNITS: \\['Hz'\\]"):
        build.build_fmu("PmpPlant", tmp_path)
    assert list(tmp_path.iterdir()) == []
    monkeypatch.undo()
    fmu = build.build_fmu("PmpPlant", tmp_path)
    assert [p.name for p in tmp_path.iterdir()] == ["PmpPlant.fmu"] and fmu == tmp_path / "PmpPlant.fmu"
    assert build.ensure_fmus(["PmpPlant"], tmp_path, quiet=True) == tmp_path


def test_a_build_folder_that_is_a_file_is_one_line_before_any_build(tmp_path, monkeypatch):
    where = tmp_path / "fmus"
    where.write_text("not a folder")
    monkeypatch.setattr(build, "build_all", lambda *a: pytest.fail("built"))
    with pytest.raises(ValueError, match=f"^{where}: is a file; an output folder is expected$"):
        build.ensure_fmus(["PmpPlant"], where, quiet=True)
