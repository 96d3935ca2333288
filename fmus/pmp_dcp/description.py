"""The DCP slave description (DCP 1.0 section 5, dcpSlaveDescription.xsd) of a one-input,
one-output rig: u [V] in, y [um] out, 1/10000 s resolution, NRT and SRT, UDP_IPv4 with DAT on the
control port (docs/rig.md)."""
from xml.etree import ElementTree as ET

from .slave import SlaveInfo

# the rig server's identity (STC_register carries it; a master reads it from this description)
PMP_RIG_UUID = "6a1e5c3d-2b47-4f80-9c1d-7e3f0a4b8d21"


def rig_info(port, uuid=PMP_RIG_UUID):
    return SlaveInfo(uuid, port, u_vr=2, y_vr=1, resolution=(1, 10000))


def _sub(parent, tag, **attrib):
    return ET.SubElement(parent, tag, {k: str(v) for k, v in attrib.items()})


def slave_description(host, port, u_range, name="pmp-rig", uuid=PMP_RIG_UUID, description="",
                      max_steps=1000000):
    """The description as UTF-8 XML bytes; u_range: the rig's (u_min, u_max) in V."""
    root = ET.Element("dcpSlaveDescription", {
        "dcpMajorVersion": "1", "dcpMinorVersion": "0", "dcpSlaveName": name, "uuid": uuid,
        "description": description, "variableNamingConvention": "flat"})
    op = _sub(root, "OpMode")
    _sub(op, "SoftRealTime")
    _sub(op, "NonRealTime", fixedSteps="false", minSteps=1, maxSteps=max_steps)
    units = _sub(root, "UnitDefinitions")
    _sub(_sub(units, "Unit", name="V"), "BaseUnit", kg=1, m=2, s=-3, A=-1)
    _sub(_sub(units, "Unit", name="um"), "BaseUnit", m=1, factor="0.000001")
    _sub(_sub(root, "TimeRes"), "Resolution", numerator=1, denominator=10000, fixed="true",
         recommended="true")
    udp = _sub(_sub(root, "TransportProtocols"), "UDP_IPv4", maxPduSize=65507)
    _sub(udp, "Control", host=host, port=port)
    # DAT u only on the control port: DAT and the STC_do_step after it are read in arrival order
    _sub(_sub(udp, "DAT_input_output", host=host), "AvailablePort", port=port)
    _sub(root, "CapabilityFlags", canAcceptConfigPdus="true", canHandleReset="true",
         canHandleVariableSteps="true", canMonitorHeartbeat="false")
    variables = _sub(root, "Variables")
    _sub(_sub(_sub(variables, "Variable", name="y", valueReference=1,
                       description="measured displacement"), "Output"), "Float64", unit="um", start="0")
    _sub(_sub(_sub(variables, "Variable", name="u", valueReference=2,
                   description="piezo drive voltage (clamped to the rig's limits)"), "Input"),
         "Float64", unit="V", start="0", min=repr(float(u_range[0])), max=repr(float(u_range[1])))
    ET.indent(root, space="  ")
    return ET.tostring(root, encoding="UTF-8", xml_declaration=True)
