"""An FMU whose shared library is missing or not named after its model identifier (FMI 2.0 sec.
2.3) is one line, found by `pmp info` and when the scenario loads, before any run: not fmpy's
traceback from a temporary folder at run time (issue 20.8)."""
import zipfile

import pytest

from tests.cosim.fixtures.cosim_fixtures import loop_text

from cosim.cli import main
from pmp.cli import main as pmp_main


def _renamed(src, dst, old, new):
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as z:
        for i in zin.infolist():
            if i.filename != old or new is not None:
                z.writestr(new if i.filename == old else i.filename, zin.read(i.filename))
    return dst


@pytest.mark.parametrize("new, holds", [("binaries/linux64/Plant.so", "binaries/linux64/Plant.so"),
                                        (None, "binaries/win64/CosimFxPlant.dll")])
def test_a_missing_or_misnamed_binary_is_one_line_before_the_run(fmus, tmp_path, capsys, new,
                                                                 holds):
    lib = "binaries/linux64/CosimFxPlant.so"
    with zipfile.ZipFile(fmus["cosim_fx_plant"]) as z:
        assert lib in z.namelist()  # the fixture as built
    bad = _renamed(fmus["cosim_fx_plant"], tmp_path / "Bad.fmu", lib, new)
    assert pmp_main(["info", str(bad)]) == 1
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and err.startswith(f"pmp info: error: {bad}: no shared library "
                                                   f"{lib} for this machine")
    assert holds in err
    text = loop_text(duration=0.01).replace('path = "CosimFxPlant.fmu"', f'path = "{bad}"')
    text = text.replace('path = "CosimFxPControl.fmu"',
                        f'path = "{fmus["cosim_fx_pcontrol"]}"')
    (tmp_path / "loop.toml").write_text(text)
    assert main(["run", str(tmp_path / "loop.toml"), "-o", str(tmp_path / "out"), "-q"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "fmu[1].path: " in err and "no shared library" in err
    assert not (tmp_path / "out").exists()  # nothing run, nothing written
