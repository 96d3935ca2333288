"""The master's errors: one line each, naming where (file, key, FMU) and what is accepted."""
from __future__ import annotations

import re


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
        self.messages = [m for m in (_own_words(x, instance, model) for x in messages) if m]
        self.result = None
        label = STATUS_NAMES.get(status, f"status {status}")
        said = " | ".join(self.messages[-5:])
        if t is None and said:  # before the step loop: the FMU's reason is the whole story
            text = f"{instance} ({model}): {said}"
        else:
            at = f" at t = {t:.6g} s" if t is not None else ""
            text = (f"{instance} ({model}): {function} returned {label}{at}"
                    + (f"; the FMU said: {said}" if said else "; the FMU logged nothing"))
        super().__init__(text)


# what pythonfmu wraps around an exception of the Python FMU; alone it says nothing new
_WRAPPER = re.compile(r"^Fatal py exception encountered:\s*(\[\w+\]\s*)?")
_NOISE = ("PyObject_CallMethod unknown error", "PyObject_CallMethod", "unknown error", "")


def _own_words(message, instance, model):
    """A logged message on one line, without the pythonfmu wrapper's words (and dropped when
    nothing else is left) and without a leading "<model> '<instance>': " (the error names both)."""
    text = _WRAPPER.sub("", " ".join(str(message).split()))
    if text in _NOISE:
        return ""
    for lead in (f"{model} '{instance}': ", f"{model} {instance}: ", f"{instance}: "):
        if text.startswith(lead):
            text = text[len(lead):]
    return text


# fmi2Status (FMI 2.0 sec. 2.1.3), named as fmpy's fmi2.py names them
fmi2OK = 0
fmi2Warning = 1
fmi2Discard = 2
fmi2Error = 3
fmi2Fatal = 4
fmi2Pending = 5
STATUS_NAMES = {fmi2OK: "fmi2OK", fmi2Warning: "fmi2Warning", fmi2Discard: "fmi2Discard",
                fmi2Error: "fmi2Error", fmi2Fatal: "fmi2Fatal", fmi2Pending: "fmi2Pending"}
