"""The rig in the loop: a DCP 1.0 slave (`pmp rig serve`) in front of the virtual platform, a
recording or an NI DAQ, with the safety rules of docs/rig.md."""
