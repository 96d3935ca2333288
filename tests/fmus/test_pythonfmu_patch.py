"""The build-time patch of pythonfmu 0.7.0's Linux library (fmus/pythonfmu_patch.py; docs/fmi-hosts.md,
"Unload"): exactly the two edits, in every built FMU, idempotent, and another library left alone."""
import zipfile
from pathlib import Path

import pythonfmu
import pytest

from fmus import pythonfmu_patch as patch

LIBRARY = Path(pythonfmu.__file__).parent / "resources/binaries/linux64/libpythonfmu-export.so"


@pytest.fixture(scope="module")
def original():
    if not LIBRARY.exists():
        pytest.skip(f"{LIBRARY}: pythonfmu ships no Linux library here")
    return LIBRARY.read_bytes()


def test_the_patch_changes_the_two_instructions_only(original):
    assert patch.state(original) == "original"
    patched = patch.patch(original)
    assert patch.state(patched) == "patched" and patch.patch(patched) == patched  # idempotent
    changed = [i for i, (a, b) in enumerate(zip(original, patched)) if a != b]
    # push %rbp -> ret at finalizePythonInterpreter; call Py_Finalize -> a 5-byte nop
    assert len(patched) == len(original) and changed == [0x2F7E4, *range(0x31DD1, 0x31DD6)]
    assert patched[0x2F7E4] == 0xC3 and patched[0x31DD1:0x31DD6] == bytes.fromhex("0f1f440000")


def test_another_library_is_refused_by_name(original):
    other = bytearray(original)
    other[0x2F7E0] ^= 0xFF  # the bytes the patch would edit are not 0.7.0's
    with pytest.raises(patch.UnknownBinary, match="unknown pythonfmu Linux library"):
        patch.state(bytes(other))
    with pytest.raises(patch.UnknownBinary):
        patch.patch(b"not a library")


@pytest.mark.parametrize("name", ["PmpPlant", "PmpController", "PmpDaq", "PmpBridge"])
def test_every_built_fmu_carries_the_patched_library(fmu_dir, original, name):
    with zipfile.ZipFile(fmu_dir / f"{name}.fmu") as z:
        library = z.read(f"binaries/linux64/{name}.so")
    assert patch.state(library) == "patched" and library == patch.patch(original)
