"""DCP 1.0 (Distributed Co-Simulation Protocol, Modelica Association) over UDP_IPv4: the one codec,
slave state machine, master sequence and slave description writer of the project (docs/rig.md).

Standard library only, relative imports only: PmpBridge.fmu ships this package in its resources
as the top-level package `pmp_dcp`; inside this repository it is `fmus.pmp_dcp`.
"""
from . import pdu
from .description import PMP_RIG_UUID, rig_info, slave_description
from .master import DcpMaster, DcpMasterError
from .slave import Slave, SlaveInfo

__all__ = ["pdu", "PMP_RIG_UUID", "rig_info", "slave_description", "DcpMaster", "DcpMasterError",
           "Slave", "SlaveInfo"]
