"""The master's errors: one line each, naming where (file, key, FMU) and what is accepted."""
from __future__ import annotations


class ScenarioError(ValueError):
    """A scenario file (or an override of it) is wrong: `<file>: <key>: <what>`."""

    def __init__(self, source, key: str, message: str):
        self.source = str(source)
        self.key = key
        self.detail = message
        where = f"{self.source}: {key}: " if key else f"{self.source}: "
        super().__init__(where + message)


class FMUError(RuntimeError):
    """An FMU returned fmi2Discard, fmi2Error or fmi2Fatal (or failed to load).

    Carries the FMU's own logged messages, and once the master has them, the samples recorded so
    far as `result` (a `cosim.Result` marked incomplete)."""

    def __init__(self, instance: str, model: str, function: str, status: int, t: float | None,
                 messages: list[str]):
        self.instance = instance
        self.model = model
        self.function = function
        self.status = status
        self.t = t
        self.messages = list(messages)
        self.result = None
        label = STATUS_NAMES.get(status, f"status {status}")
        at = f" at t = {t:.6g} s" if t is not None else ""
        said = ("; the FMU said: " + " | ".join(" ".join(m.split()) for m in self.messages[-5:])
                if self.messages else "; the FMU logged nothing")
        super().__init__(f"{instance} ({model}): {function} returned {label}{at}{said}")


# fmi2Status (FMI 2.0 sec. 2.1.3), named as fmpy's fmi2.py names them
fmi2OK = 0
fmi2Warning = 1
fmi2Discard = 2
fmi2Error = 3
fmi2Fatal = 4
fmi2Pending = 5
STATUS_NAMES = {fmi2OK: "fmi2OK", fmi2Warning: "fmi2Warning", fmi2Discard: "fmi2Discard",
                fmi2Error: "fmi2Error", fmi2Fatal: "fmi2Fatal", fmi2Pending: "fmi2Pending"}
