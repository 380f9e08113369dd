"""The cell's state machine, every state, event and transition in one table.

    state        event                   next         (what happens meanwhile)
    -----------  ----------------------  -----------  ---------------------------------
    idle         train                   nominal      standstill samples of all signals
    idle         model_loaded            ready        the last good model from disk
    idle / ready model_dropped           idle         a reload the model no longer fits
    nominal      nominal_done            training     the trace motion per DOF
    training     training_done           identifying  the trace is stored, then solved
    identifying  identified              ready        the model is stored, versioned
    identifying  identification_failed   idle         the model was refused (report)
    ready        train                   nominal      retraining
    ready        correct                 controlling  a production cycle
    ready        nominal                 nominal      a nominal re-teach: s0 again, J kept
    nominal      retaught                ready        the new s0 is stored, versioned
    controlling  converged               ready
    controlling  control_failed          ready        the job ends with its reason
    any working  link_lost               fault        safe state: no motion
    any working  sensor_failed           fault        when the rest cannot see every DOF
    any working  abort                   idle / ready (ready when a model exists)
    fault        recovered               idle / ready
    fault        model_dropped           fault        (recovered then goes to idle)
A job asked for in a state that has no such transition is refused with the reason.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

IDLE, NOMINAL, TRAINING, IDENTIFYING = "idle", "nominal", "training", "identifying"
READY, CONTROLLING, FAULT = "ready", "controlling", "fault"
STATES = (IDLE, NOMINAL, TRAINING, IDENTIFYING, READY, CONTROLLING, FAULT)
WORKING = (NOMINAL, TRAINING, IDENTIFYING, CONTROLLING)

TRANSITIONS: dict[tuple[str, str], str] = {
    (IDLE, "train"): NOMINAL,
    (IDLE, "model_loaded"): READY,
    (NOMINAL, "nominal_done"): TRAINING,
    (TRAINING, "training_done"): IDENTIFYING,
    (IDENTIFYING, "identified"): READY,
    (IDENTIFYING, "identification_failed"): IDLE,
    (READY, "train"): NOMINAL,
    (READY, "correct"): CONTROLLING,
    (READY, "model_loaded"): READY,
    (READY, "nominal"): NOMINAL,
    (NOMINAL, "retaught"): READY,
    **{(state, "model_dropped"): state for state in (IDLE, FAULT)},
    (READY, "model_dropped"): IDLE,
    (CONTROLLING, "converged"): READY,
    (CONTROLLING, "control_failed"): READY,
    **{(state, "link_lost"): FAULT for state in WORKING},
    **{(state, "sensor_failed"): FAULT for state in WORKING},
}
# decided by whether a model exists: back to ready with one, to idle without
BACK = {(state, "abort") for state in WORKING} | {(FAULT, "recovered")}


class TransitionRefusedError(RuntimeError):
    """An event that the current state does not take (a job asked for at the wrong time)."""


@dataclass(frozen=True)
class Transition:
    at: float
    source: str
    event: str
    target: str
    reason: str


@dataclass
class CellStateMachine:
    state: str = IDLE
    has_model: bool = False
    history: list[Transition] = field(default_factory=list)
    listeners: list[Callable[[Transition], object]] = field(default_factory=list)  # logs, metrics
    clock: Callable[[], float] = time.monotonic

    def can(self, event: str) -> bool:
        return (self.state, event) in TRANSITIONS or (self.state, event) in BACK

    def handle(self, event: str, reason: str = "") -> Transition:
        key = (self.state, event)
        if key in TRANSITIONS:
            target = TRANSITIONS[key]
        elif key in BACK:
            target = READY if self.has_model else IDLE
        else:
            allowed = sorted(e for s, e in (*TRANSITIONS, *BACK) if s == self.state)
            raise TransitionRefusedError(
                f"{event!r} is not possible while {self.state}; possible: {', '.join(allowed)}"
            )
        if event in ("identified", "model_loaded"):
            self.has_model = True
        if event == "model_dropped":
            self.has_model = False
        transition = Transition(self.clock(), self.state, event, target, reason)
        self.state = target
        self.history.append(transition)
        for listener in self.listeners:
            listener(transition)
        return transition
