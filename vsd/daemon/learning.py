"""The daemon's side of the Jacobian that learns from production (``identification.learn``,
numerics in ``vsd.identification.online``).

After every converged correction job the runner hands the job's run record here. The pairs
are added to the learner of the trained model in use; a candidate that passes its checks is
stored as a new model version (its ``quality.learned`` says where it comes from) and is the
model of the *next* job — the job that just ended ran on the model it started with, and the
runner calls this only between jobs.

A training, or the operator choosing a version, starts the learner over from that model. The
accumulated data live in memory only: after a restart the learner begins again from the
model on disk (the stored control runs stay for the report).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
import structlog

from vsd.config import CellConfig
from vsd.identification.online import LearnSettings, OnlineJacobian
from vsd.model_store import ModelStore, StoredModel

log = structlog.get_logger("vsd")
# a candidate that moves no weight by more than this share of the largest is not stored
# (else every production job would add a model version)
MIN_MOVE = 0.01


def learn_settings(config: CellConfig) -> LearnSettings:
    """The config section's figures, with the training's quality bars."""
    ident = config.identification
    figures = ident.learn.model_dump(exclude={"enabled"})
    return LearnSettings(**figures, min_cod=ident.min_cod, max_condition=ident.max_condition)


class ProductionLearning:
    """One learner per trained model; ``after_job`` → the new model version or None."""

    def __init__(self, store: ModelStore, say: Callable[[str], None]):
        self.store, self.say = store, say
        self.config: CellConfig | None = None
        self.learner: OnlineJacobian | None = None
        self.trained: int | None = None  # the version the learner started from
        self.ours: set[int] = set()  # versions it stored
        self.last: dict[str, Any] = {}  # the last decision, for the status

    def _learner_for(
        self, config: CellConfig, model: StoredModel, dofs: list[str]
    ) -> OnlineJacobian | None:
        ours = model.version == self.trained or model.version in self.ours
        if self.learner is not None and ours and config == self.config:
            return self.learner
        if not set(dofs) <= set(model.dofs):
            return None
        self.config = config
        training = config.training
        tau = np.array([training.half_range(d) ** 2 / 3.0 for d in model.dofs])
        base = "feature" if config.identification.method == "feature" else "weighted"
        self.learner = OnlineJacobian(
            model.J, model.F, model.noise, model.dofs, model.signals, dofs, tau,
            learn_settings(config), base=base,
        )  # fmt: skip
        self.trained, self.ours = model.version, set()
        return self.learner

    def after_job(
        self, config: CellConfig, model: StoredModel | None, run: Mapping[str, Any]
    ) -> StoredModel | None:
        """A converged job's run record: learn from it; the model to use from now on when a
        candidate passed (stored), else None (the current model stays). Never raises: a
        learning that fails leaves the model in use as it is."""
        if not config.identification.learn.enabled or model is None:
            return None
        try:
            return self._after_job(config, model, run)
        except Exception as exc:  # the job's record must not depend on the learning
            log.exception("learning from the job failed; the model stays")
            self.last = {"decision": "failed", "reasons": [f"{type(exc).__name__}: {exc}"]}
            return None

    def _after_job(
        self, config: CellConfig, model: StoredModel, run: Mapping[str, Any]
    ) -> StoredModel | None:
        dofs, signals = list(run.get("dofs", [])), list(run.get("signals", []))
        if signals != list(model.signals):
            return None
        if run.get("mode") == "async":
            # its samples were taken while the robot moved, each signal at its own instant:
            # the learner would take the timing for a changed sensitivity
            why = "an async job: its samples were taken while the robot moved"
            if self.last.get("decision") != "skipped":
                log.info("production learning skips async jobs", why=why)
            self.last = {"decision": "skipped", "reasons": [why]}
            return None
        learner = self._learner_for(config, model, dofs)
        if learner is None or not learner.add_job(learner.pairs(run.get("steps", []))):
            return None
        candidate = learner.candidate()
        if candidate is None:
            self.last = {"jobs": len(learner.jobs), "decision": "collecting"}
            return None
        verdict = learner.judge(candidate, model.J)
        relearnt, untrusted = list(candidate.relearnt), list(candidate.untrusted)
        self.last = {
            "jobs": len(learner.jobs),
            "decision": "accepted" if verdict.accepted else "refused",
            "reasons": verdict.reasons,
            "relearnt": relearnt,
            "untrusted": untrusted,
            "from_version": self.trained,
        }
        if not verdict.accepted:
            log.info("learnt model refused", reasons=verdict.reasons, jobs=len(learner.jobs))
            return None
        moved = float(np.abs(candidate.J - model.J).max())
        before = (model.quality.get("learned") or {}).get("relearnt", [])
        if moved <= MIN_MOVE * float(np.abs(model.J).max()) and set(relearnt) == set(before):
            self.last["decision"] = "unchanged"  # not worth a version of its own
            return None
        quality = {
            **{k: v for k, v in model.quality.items() if k != "learned"},
            "learned": {
                "from_version": self.trained,
                "jobs": candidate.jobs,
                "relearnt": relearnt,
                "untrusted": untrusted,
                "held_out": verdict.figures,
                "confidence": {name: col.relative_error for name, col in candidate.columns.items()},
            },
        }
        # the robot's joints are the trained ones: the joint play stays with the new J
        kept = {
            k: getattr(model, k)
            for k in ("dofs", "signals", "s0", "r0", "noise", "trace", "joint_play")
        }
        version = self.store.save(
            **kept, J=candidate.J, F=candidate.F, quality=quality, config_hash=model.config_hash
        )
        self.ours.add(version)
        learner.changed |= set(relearnt)  # relearnt from now on
        self.last["version"] = version
        changed = f"; {', '.join(relearnt)} relearnt from production" if relearnt else ""
        self.say(
            f"model version {version} learnt from {candidate.jobs} production jobs "
            f"(from version {self.trained}{changed}); used from the next job"
        )
        log.info("learnt model stored", version=version, **verdict.figures)
        return self.store.load(version)
