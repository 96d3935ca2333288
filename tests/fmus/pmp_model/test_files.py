"""fmus/pmp_model/files.py's reader of parameter files: the one reader of their FMU tables (the
master's parameter_file, `pmp build --parameters`, `pmp rig serve --parameters`)."""
import tomllib

import pytest

from fmus.pmp_model.files import dumps_toml, read_fmu_tables

IDENT = ('fitted = "2026-12-15"\n[identification]\ncreated = "2026-12-15"\n'
         '[plant]\nd = 1.25\nmode = 2\non = true\nfile = "a.csv"\nb = [0.0, 1.0]\n'
         '[plant.fit]\nrms_um = 0.1\n[controller]\nkp = 0.2\n')


def write(tmp_path, text, name="p.toml"):
    p = tmp_path / name
    p.write_bytes(text if isinstance(text, bytes) else text.encode())
    return p


def test_scalars_of_every_table_arrays_and_nested_tables_skipped(tmp_path):
    p = write(tmp_path, IDENT)
    assert read_fmu_tables(p) == {"identification": {"created": "2026-12-15"},
                                  "plant": {"d": 1.25, "mode": 2, "on": True, "file": "a.csv"},
                                  "controller": {"kp": 0.2}}
    assert read_fmu_tables(p, ["controller"]) == {"controller": {"kp": 0.2}}
    assert read_fmu_tables(p, ["bouc_wen", "controller"], require="any") == {"controller": {"kp": 0.2}}


def test_the_projects_writer_reads_back_bit_for_bit(tmp_path):
    tables = {"plant": {"d": 0.1 + 0.2, "fit": {"rms_um": 1e-3}}, "controller": {"pi_r[1]": 1 / 3}}
    p = write(tmp_path, dumps_toml(tables))
    assert read_fmu_tables(p) == {"plant": {"d": 0.1 + 0.2}, "controller": {"pi_r[1]": 1 / 3}}


def test_the_writer_quotes_what_toml_does_not_take_bare():
    # a non-ASCII key is no bare key, and DEL is refused unescaped in a basic string
    tables = {"t": {"µ_um": 1.5, "note": "a\x7fb \"q\" \\ \n\tü", "pi_r[1]": 2}}
    assert tomllib.loads(dumps_toml(tables)) == tables


@pytest.mark.parametrize("text,names,require,fragment", [
    (IDENT, ["bouc_wen", "plant"], "all", "has no table [bouc_wen] (tables: identification, plant, controller)"),
    (IDENT, ["bouc_wen", "linear"], "any", "has no table [bouc_wen] or [linear] (tables: identification"),
    ("plant = 1.0\n", ["plant"], "all", "has no table [plant] (tables: none)"),
    ("[plant\n", None, "all", "not valid TOML (Expected ']'"),
    (b"[plant]\nd = '\xff'\n", None, "all", "not valid TOML ('utf-8' codec can't decode"),
    (None, None, "all", "no such file"),
])
def test_errors_are_one_line_naming_the_file(tmp_path, text, names, require, fragment):
    p = write(tmp_path, text) if text is not None else tmp_path / "p.toml"
    with pytest.raises(ValueError) as info:
        read_fmu_tables(p, names, require)
    msg = str(info.value)
    assert msg.startswith(f"{p}: ") and fragment in msg and "\n" not in msg, msg


def test_a_folder_is_named_as_one(tmp_path):
    with pytest.raises(ValueError, match=r"p.toml: is a folder; a TOML parameter file is expected"):
        read_fmu_tables((tmp_path / "p.toml").mkdir() or tmp_path / "p.toml")
