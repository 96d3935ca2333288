"""PmpBridge.fmu's model description: the plant's interface plus the bridge's parameters, and
the DCP codec shipped beside the model core (docs/rig.md)."""
import zipfile

import pytest
from fmpy import read_model_description
from fmpy.validation import validate_fmu


def test_bridge_fmu_validates_and_has_the_plant_interface(fmu_dir):
    path = fmu_dir / "PmpBridge.fmu"
    assert validate_fmu(str(path)) == []
    md = read_model_description(str(path))
    v = {x.name: x for x in md.modelVariables}
    assert (v["u"].causality, v["u"].unit) == ("input", "V")
    assert (v["y"].causality, v["y"].unit) == ("output", "um")
    params = {n: (v[n].type, v[n].start) for n in v if v[n].causality == "parameter"}
    assert params == {"host": ("String", "127.0.0.1"), "port": ("Integer", "8080"),
                      "timeout_ms": ("Integer", "1000"), "u_min": ("Real", "0"),
                      "u_max": ("Real", "150"), "op_mode": ("String", "nrt"),
                      "uuid": ("String", "6a1e5c3d-2b47-4f80-9c1d-7e3f0a4b8d21")}
    # y has no direct feedthrough: the plant's timing
    (out,) = md.outputs
    assert out.variable.name == "y" and out.dependencies == []
    # a rig's state cannot be saved or restored, so the bridge does not claim it can
    cs = md.coSimulation
    assert not cs.canGetAndSetFMUstate and not cs.canSerializeFMUstate
    plant = read_model_description(str(fmu_dir / "PmpPlant.fmu")).coSimulation
    assert plant.canGetAndSetFMUstate and plant.canSerializeFMUstate
    with zipfile.ZipFile(path) as z:
        names = set(z.namelist())
    assert {"resources/pmp_dcp/pdu.py", "resources/pmp_dcp/master.py", "resources/pmp_bridge_fmu.py"} <= names
    # the codec is the bridge's alone: the model FMUs ship the core only
    for name in ("PmpPlant", "PmpController", "PmpDaq"):
        with zipfile.ZipFile(fmu_dir / f"{name}.fmu") as z:
            packages = {n.split("/")[1] for n in z.namelist() if n.count("/") > 1 and n.startswith("resources/")}
        assert "pmp_model" in packages and "pmp_dcp" not in packages, (name, packages)


def test_bridge_without_a_rig_fails_its_initialisation_with_the_address(fmu_dir, tmp_path):
    # through the master, which calls an instance nothing more after fmi2Fatal (pythonfmu's status
    # for the failed initialisation): freeing it again would corrupt the process
    import socket
    from cosim import Scenario, run
    from cosim.errors import FMUError
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]   # bound, never answering: a timeout
        f = tmp_path / "norig.toml"
        f.write_text(f'duration = 0.001\n[[fmu]]\nname = "plant"\npath = "PmpBridge.fmu"\n'
                     f'[fmu.parameters]\nport = {port}\ntimeout_ms = 100\n')
        with pytest.raises(FMUError) as info:
            run(Scenario.load(f, build_dir=fmu_dir), progress=False)
    assert f"rig at 127.0.0.1:{port}: timeout: no reply within 100 ms while waiting for STC_register" in str(info.value)
