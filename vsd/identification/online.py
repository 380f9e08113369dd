"""A Jacobian that learns from production (thesis 4.5.3 and 8.3, beyond the thesis).

Every converged correction job is a small identification experiment: the controller's
approach from a displaced part moves the robot through a sequence of poses and measures the
control signals at each. Within one job the part does not move, so the differences to the
job's mean are clean (ΔR, ΔS) pairs — the part's offset, its form deviation and the
robot's repeatability error all cancel. The direct solution (4.5.3) can
identify from such data; one job moves along one direction only (the steps shrink along
the first error), but parts placed at random make the jobs together excite every DOF, at no
cost in production time.

The update is recursive least squares with forgetting, in information form, on the Feature
Jacobian (well posed: the jobs together excite every controlled DOF, while ΔS never
excites the form directions a J-domain fit would have to guess), regularised toward the
trained model; per signal j, over the learned DOFs:

    f_j = (μ T + Σ_jobs φ^age ΔRᵀΔR)⁻¹ (μ T f_j,trained + Σ_jobs φ^age ΔRᵀ ΔS_j)

T = diag(τ) is the information one training sample carries per DOF (τ: the mean square
training deviation), μ how many samples the trained model counts for, φ the weight a job
loses per later job (the prior is not forgotten). J follows from F by the configured
method: J = base(F) + (J₀ − base(F₀)), base = F⁺ (feature) or W (F W)⁺ (every other): exact
for the feature and weighted methods, and for the direct types the method's own part of
the trained J (shrinkage, sparsity) is kept while the inversion follows F.

A prior keeps what it knows, and it knows the wrong thing about a signal whose sensor was
replaced or re-adjusted (the thesis saw its methods "favour the known sensors over the new
sensors"). So each signal's column is also estimated from production alone (ΔS_j = ΔR f_j,
least squares over the jobs), with its standard error: a signal whose estimate differs
significantly from the trained F is *changed*, and a changed (or newly added) signal loses
its prior — its column is production's alone, and J is re-derived from the whole F, so its
weight is what a training would give it — once its column is known to a relative standard
error below ``trust``. Until then a new signal's row stays zero (J without it, as for a
failed sensor) and a changed one keeps its trained column.

Pure numerics: no I/O; the daemon's hook is ``vsd.daemon.learning``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from vsd.identification.linalg import condition_number, pinv

# a measurement is one rigid displacement when each known signal is within this many σ plus
# this share of its explained change (``OnlineJacobian.consistent``)
CONSISTENT_SIGMAS = 8.0
CONSISTENT_SHARE = 0.1
# the jobs must move each learned direction with at least this many times the variance of the
# displacement's own noise before a column is estimated (``OnlineJacobian._excited``)
EXCITATION = 25.0


@dataclass(frozen=True)
class LearnSettings:
    forgetting: float = 0.9  # φ per job: older jobs count less (memory ~ 1/(1 − φ) jobs)
    prior_samples: float = 200.0  # μ: how many training samples the trained J counts for
    min_jobs: int = 3  # jobs accumulated before a candidate is made
    trust: float = 0.05  # relative standard error below which a signal's column is known
    change: float = 0.05  # relative change of a column (and 4 standard errors) = changed
    # form sensitivity may exceed the trained model's by this share at most (a sensor that
    # lost sensitivity truly needs larger weights; the bound is against the trained model,
    # not the current one, so that accepted updates cannot creep upwards)
    worsening: float = 0.25
    max_condition: float = 100.0
    min_cod: float = 0.95  # per DOF on the held-out job
    cod_slack: float = 1e-4  # a held-out COD this much below the current one is as good

    def __post_init__(self) -> None:
        if not 0.0 < self.forgetting <= 1.0:
            raise ValueError("forgetting must be in (0, 1]")
        for name in ("prior_samples", "trust", "change", "worsening", "cod_slack"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be finite and > 0, got {value!r}")
        if self.min_jobs < 2:
            raise ValueError("min_jobs must be ≥ 2 (one job is held out)")


@dataclass(frozen=True)
class JobPairs:
    """One job's (ΔR, ΔS): poses and signals relative to the job's means."""

    dR: np.ndarray  # k×c: the commanded displacement (the controlled DOFs), for the record:
    # the fit uses the displacement the known signals saw (``OnlineJacobian._sums``)
    dS: np.ndarray  # k×n
    dropped: int = 0  # steps left out (a missing value, or not one rigid displacement)

    def __len__(self) -> int:
        return len(self.dR)


def job_pairs(
    steps: Sequence[dict],
    n_signals: int,
    keep: Callable[[np.ndarray], np.ndarray] | None = None,
) -> JobPairs:
    """The pairs of one job's run record (``Controller.run_record``: each step's ``ds``,
    ``correction`` and ``total``; the pose the signals were taken at is total − correction),
    centred on the job's means: what stays constant within a job (the part's offset and
    form, the robot's repeatability error) drops out, and no single measurement's noise
    is shared by every pair. Steps with a missing or non-finite value are left out, and
    those ``keep`` (the steps' signals, k×n → k booleans) refuses."""
    poses, signals = [], []
    for step in steps:
        ds = np.array([np.nan if v is None else v for v in step["ds"]], float)
        pose = np.asarray(step["total"], float) - np.asarray(step["correction"], float)
        if ds.shape == (n_signals,) and np.all(np.isfinite(ds)) and np.all(np.isfinite(pose)):
            poses.append(pose)
            signals.append(ds)
    dropped = len(steps) - len(poses)
    if len(poses) >= 2 and keep is not None:
        mask = np.asarray(keep(np.array(signals)), bool)
        dropped += int((~mask).sum())
        poses = [p for p, k in zip(poses, mask, strict=True) if k]
        signals = [s for s, k in zip(signals, mask, strict=True) if k]
    if len(poses) < 2:
        width = len(poses[0]) if poses else 0
        return JobPairs(np.zeros((0, width)), np.zeros((0, n_signals)), dropped)
    P, S = np.array(poses), np.array(signals)
    return JobPairs(P - P.mean(axis=0), S - S.mean(axis=0), dropped)


@dataclass(frozen=True)
class SignalColumn:
    """A signal's Feature Jacobian column as production shows it."""

    f: np.ndarray  # c: ∂s/∂r over the controlled DOFs
    stderr: np.ndarray  # c
    relative_error: float  # ‖stderr‖ / ‖f‖: the confidence (small is good)
    changed: bool  # differs significantly from the trained column


@dataclass(frozen=True)
class Candidate:
    J: np.ndarray  # n×m
    F: np.ndarray  # m×n: the updated Feature Jacobian (the form check and re-derivation use it)
    jobs: int  # jobs it was fitted on
    untrusted: tuple[str, ...]  # changed or new signals not known well enough: rows zero
    relearnt: tuple[str, ...]  # changed or new signals whose row comes from production
    columns: dict[str, SignalColumn] = field(default_factory=dict)
    # signals the displacement was not measured with (changed or new; judged without them)
    excluded: tuple[str, ...] = ()


@dataclass(frozen=True)
class Verdict:
    accepted: bool
    reasons: list[str]  # why refused (empty: accepted)
    figures: dict  # candidate and current: held-out COD per DOF, κ, form sensitivity


class OnlineJacobian:
    """The production data of a model and the candidates they give.

    ``J0`` (n×m), ``F0`` (m×n), ``noise`` (n): the trained model; ``learned``: the DOFs
    whose columns are learnt (the controlled ones; the others keep their trained column);
    ``tau``: mean square training deviation per DOF (m); ``new``: signals the model knows
    nothing about (added after training: their F column and J row are ignored)."""

    def __init__(
        self,
        J0: np.ndarray,
        F0: np.ndarray,
        noise: np.ndarray,
        dofs: Sequence[str],
        signals: Sequence[str],
        learned: Sequence[str],
        tau: np.ndarray,
        settings: LearnSettings | None = None,
        new: Sequence[str] = (),
        base: str = "weighted",
    ):
        self.J0, self.F0 = np.asarray(J0, float), np.asarray(F0, float)
        self.noise = np.asarray(noise, float)
        self.dofs, self.signals = list(dofs), list(signals)
        n, m = len(self.signals), len(self.dofs)
        if self.J0.shape != (n, m) or self.F0.shape != (m, n) or self.noise.shape != (n,):
            raise ValueError(f"J0, F0 and noise do not fit {n} signals × {m} DOFs")
        unknown = (set(learned) - set(self.dofs)) | (set(new) - set(self.signals))
        if unknown:
            raise ValueError(f"unknown DOFs or signals: {', '.join(sorted(unknown))}")
        if not (np.all(np.isfinite(self.J0)) and np.all(np.isfinite(self.F0))):
            raise ValueError("the trained J and F must be finite")
        self.learned = [self.dofs.index(d) for d in learned]
        self.tau = np.asarray(tau, float)
        if self.tau.shape != (m,) or not np.all(np.isfinite(self.tau) & (self.tau > 0)):
            raise ValueError("tau needs one finite positive value per DOF")
        self.settings = settings or LearnSettings()
        self.new = set(new)
        # signals a stored model relearnt: kept out of the reference and relearnt from then
        # on (so that one job's noise cannot flip a changed sensor back to its old column)
        self.changed: set[str] = set()
        self.base = base
        floor = 1e-6 * max(float(np.nanmax(self.noise, initial=0.0)), 1e-12)
        self.sigma = np.where(np.isfinite(self.noise), np.maximum(self.noise, floor), floor)
        self.jobs: list[JobPairs] = []

    # data ---------------------------------------------------------------------------------
    def consistent(self, S: np.ndarray) -> np.ndarray:
        """Which of a job's measurements (k×n signals) show one rigid displacement: each
        known signal's residual against the displacement all of them saw (W (F₀ W)⁺),
        about the job's median residual (the part's form and offset are the same at every
        step), within 8 σ plus 10 % of the change the displacement explains. A measurement
        where two or more signals are off is left out: its signals were not taken at one
        pose (on the loaded simulated cell, the camera's frame of the approach's last pose
        beside the lasers' of the standing robot). One signal off is what a changed sensor
        looks like, and is kept."""
        S = np.asarray(S, float)
        reference = self._reference(set())
        known = np.array([s not in self.new for s in self.signals])
        if reference is None or len(S) < 3:
            return np.ones(len(S), bool)
        explained = (S @ reference) @ self.F0[self.learned]
        residual = S - explained
        residual -= np.median(residual, axis=0)
        change = np.abs(explained - np.median(explained, axis=0))
        tolerance = CONSISTENT_SIGMAS * self.sigma + CONSISTENT_SHARE * change
        off = (np.abs(residual) > tolerance) & known
        return off.sum(axis=1) < 2

    def pairs(self, steps: Sequence[dict]) -> JobPairs:
        """A job's run record as pairs, its inconsistent measurements left out."""
        return job_pairs(steps, len(self.signals), keep=self.consistent)

    def add_job(self, pairs: JobPairs) -> bool:
        """Keep a job's pairs (False: too few or not finite, nothing kept)."""
        c, n = len(self.learned), len(self.signals)
        if len(pairs) < 1 or pairs.dR.shape[1] != c or pairs.dS.shape[1] != n:
            return False
        if not (np.all(np.isfinite(pairs.dR)) and np.all(np.isfinite(pairs.dS))):
            return False
        self.jobs.append(pairs)
        # jobs weighing less than 1e-6 no longer change anything
        phi = self.settings.forgetting
        if phi < 1.0:
            keep = int(np.ceil(np.log(1e-6) / np.log(phi))) + 1
            self.jobs = self.jobs[-keep:]
        return True

    # the pose the known signals see ------------------------------------------------------
    def _reference(self, excluded: set[int]) -> np.ndarray | None:
        """n×c: Δr̂ = ΔS · this gives the learned DOFs' displacement as the trained model's
        signals outside ``excluded`` (and the new ones) see it — W (F₀ W)⁺ over them; None
        when they no longer see every learned DOF."""
        use = np.array(
            [j not in excluded and s not in self.new for j, s in enumerate(self.signals)]
        )
        F = self.F0[:, use]
        if not use.any() or condition_number(F[self.learned]) > 1e6:
            return None
        return _weighted_without(self.F0, self.sigma, use)[:, self.learned]

    def _sums(self, jobs: Sequence[JobPairs], reference: np.ndarray):
        """Σ φ^age of ΔR̂ᵀΔR̂ and ΔR̂ᵀΔS over ``jobs`` (newest age 0), ΔR̂ = ΔS · reference:
        the displacement the known signals saw, not the commanded one — a robot's play
        leaves the arm behind the commanded pose by up to its band, and after a reversal
        the arm stands still while the commanded pose moves (the simulated cell's commanded
        Z moved 0.1 mm in five steps while its lasers saw nothing)."""
        n, c = len(self.signals), len(self.learned)
        RR, RS = np.zeros((c, c)), np.zeros((c, n))
        phi = self.settings.forgetting
        for age, job in enumerate(reversed(jobs)):
            w = phi**age
            dR = job.dS @ reference
            RR += w * dR.T @ dR
            RS += w * dR.T @ job.dS
        return RR, RS

    # the per-signal view -------------------------------------------------------------------
    def columns(self, jobs: Sequence[JobPairs] | None = None) -> dict[str, SignalColumn]:
        """Each signal's F column over the learned DOFs from production, with its standard
        error; empty while the jobs do not excite every learned DOF. A signal is tested
        against the displacement the *other* known signals saw; the most significantly
        changed one is left out of that reference and the others tested again, until none
        is changed (so one changed sensor does not make the others look changed)."""
        return self._flagged(self.jobs if jobs is None else jobs)[0]

    def _flagged(self, jobs: Sequence[JobPairs]) -> tuple[dict[str, SignalColumn], set[int]]:
        """The columns and the signals left out of the reference: of the signals found
        changed, the one whose leaving out explains the others best (fewest still changed,
        then the least significant gaps) is left out, and so on while any is changed and
        the rest still see every learned DOF."""
        excluded = {j for j, s in enumerate(self.signals) if s in self.new | self.changed}
        out = self._columns(jobs, excluded)
        while True:
            flagged = [j for j, c in enumerate(out.values()) if c.changed and j not in excluded]
            best: tuple[tuple[int, float], int, dict[str, SignalColumn]] | None = None
            for j in flagged:
                trial = self._columns(jobs, excluded | {j})
                if not trial:
                    continue
                left = [
                    self._significance(c, k)
                    for k, c in enumerate(trial.values())
                    if c.changed and k not in excluded | {j}
                ]
                score = (len(left), sum(left))
                if best is None or score < best[0]:
                    best = (score, j, trial)
            if best is None:  # nothing changed, or the rest would no longer see
                return out, excluded
            excluded.add(best[1])
            out = best[2]

    def _excited(self, jobs: Sequence[JobPairs], reference: np.ndarray, RR: np.ndarray) -> bool:
        """Whether the jobs moved every learned DOF direction well above the noise of the
        displacement the reference signals see (generalised eigenvalues of ΔR̂ᵀΔR̂ against
        the weighted count of samples times that noise's covariance at least
        ``EXCITATION``): in a direction hardly moved, the noise of the displacement itself
        biases the fit, which its standard error does not show (one job's approach moves
        along one line; its other directions were fitted to noise and looked changed)."""
        phi = self.settings.forgetting
        count = sum(phi**age * len(job) for age, job in enumerate(reversed(jobs)))
        noise = reference.T @ (reference * self.sigma[:, None] ** 2) * count
        noise += np.eye(len(noise)) * 1e-12 * max(float(np.trace(noise)), 1e-300)
        try:
            L = np.linalg.cholesky(noise)
        except np.linalg.LinAlgError:
            return False
        inner = np.linalg.solve(L, np.linalg.solve(L, RR).T)
        return bool(condition_number(RR) <= 1e8 and np.linalg.eigvalsh(inner).min() >= EXCITATION)

    def _significance(self, column: SignalColumn, j: int) -> float:
        gap = float(np.linalg.norm(column.f - self.F0[self.learned, j]))
        return gap / max(float(np.linalg.norm(column.stderr)), 1e-300)

    def _columns(self, jobs: Sequence[JobPairs], excluded: set[int]) -> dict[str, SignalColumn]:
        count = sum(len(j) for j in jobs)
        c = len(self.learned)
        if count <= c:
            return {}
        out = {}
        for j, name in enumerate(self.signals):
            reference = self._reference(excluded | {j})
            if reference is None:
                return {}
            RR, RS = self._sums(jobs, reference)
            if not self._excited(jobs, reference, RR):
                return {}
            inverse = np.linalg.inv(RR)
            f = inverse @ RS[:, j]
            residual = np.concatenate([job.dS[:, j] - job.dS @ reference @ f for job in jobs])
            variance = max(float(residual @ residual) / (count - c), self.sigma[j] ** 2)
            stderr = np.sqrt(variance * np.diag(inverse))
            size = float(np.linalg.norm(f))
            relative = float(np.linalg.norm(stderr)) / size if size > 0 else float("inf")
            trained = self.F0[self.learned, j]
            gap = float(np.linalg.norm(f - trained))
            changed = name in self.new or (
                gap > 4.0 * float(np.linalg.norm(stderr))
                and gap > self.settings.change * max(float(np.linalg.norm(trained)), size)
            )
            out[name] = SignalColumn(f, stderr, relative, changed)
        return out

    # the candidate --------------------------------------------------------------------------
    def candidate(self, holdout: int = 1) -> Candidate | None:
        """J from every job but the newest ``holdout`` (kept to judge it); None while fewer
        than ``min_jobs`` jobs are in."""
        if len(self.jobs) < max(self.settings.min_jobs, holdout + 1):
            return None
        used = self.jobs[: len(self.jobs) - holdout] if holdout else self.jobs
        columns, excluded = self._flagged(used)  # no columns yet: the new signals unknown
        reference = self._reference(excluded)
        if reference is None:
            return None
        changed = sorted(excluded)
        halves = [self._columns(used[start::2], excluded) for start in (0, 1)]
        known = [
            j
            for j in changed
            if self.signals[j] in columns
            and columns[self.signals[j]].relative_error <= self.settings.trust
            and self._halves_agree(self.signals[j], halves)
        ]
        untrusted = [j for j in changed if j not in known]
        J, F = self._solve(used, reference, columns, known, untrusted)
        return Candidate(
            J,
            F,
            len(used),
            tuple(self.signals[j] for j in untrusted),
            tuple(self.signals[j] for j in known),
            columns,
            tuple(self.signals[j] for j in changed),
        )

    def _halves_agree(self, name: str, halves: list[dict[str, SignalColumn]]) -> bool:
        """The column from every other job and from the jobs between agree within twice
        ``trust`` of its size: the standard error assumes the residuals are noise, and
        errors that are not (a tilt the robot's play adds, a job's approach that moved two
        DOFs together) do not shrink with it — on the simulated cell's jobs a column with 2 %
        relative standard error was off by 13 % in one DOF after five jobs."""
        if any(name not in half for half in halves):
            return False  # half of the jobs do not see every DOF yet
        a, b = (half[name].f for half in halves)
        size = max(float(np.linalg.norm(a)), float(np.linalg.norm(b)))
        return size > 0 and float(np.linalg.norm(a - b)) <= 2 * self.settings.trust * size

    def _solve(self, jobs, reference, columns, relearnt: list[int], untrusted: list[int]):
        """F from the trained F and the production data (RLS in information form, per
        signal column over the learned DOFs, on the displacement the unchanged signals saw);
        J = base(F) + (J₀ − base(F₀)): the configured method's own part (a lasso's
        sparsity, the direct solution's shrinkage) is kept and the inversion of F follows
        the update — exactly the configured method for the feature and weighted methods. A
        relearnt signal's column has no prior (production alone: its column as tested), an
        untrusted one is left out (row zero)."""
        n = len(self.signals)
        RR, RS = self._sums(jobs, reference)
        T = np.diag(self.tau[self.learned]) * self.settings.prior_samples
        F = self.F0.copy()
        F[self.learned] = np.linalg.solve(T + RR, T @ self.F0[self.learned] + RS)
        for j in relearnt:
            F[self.learned, j] = columns[self.signals[j]].f
        F[:, untrusted] = self.F0[:, untrusted]  # not known well enough to move anything
        # a new signal the model knows nothing of is left out until it is known (row zero);
        # a changed one not yet known keeps its trained column (a suspicion alone does not
        # take a sensor out: the control's form check guards against a broken one)
        use = np.array([not (j in untrusted and s in self.new) for j, s in enumerate(self.signals)])
        own = self.J0 - self._base(self.F0, np.ones(n, bool))
        own[~use] = 0.0
        return self._base(F, use) + own, F

    def _base(self, F: np.ndarray, use: np.ndarray) -> np.ndarray:
        """F⁺ (feature) or W (F W)⁺ (every other method) over the used signals."""
        sigma = np.ones(len(self.sigma)) if self.base == "feature" else self.sigma
        return _weighted_without(F, sigma, use)

    # acceptance ------------------------------------------------------------------------------
    def judge(self, candidate: Candidate, current: np.ndarray, holdout: int = 1) -> Verdict:
        """Accept only what is at least as good as ``current`` (n×m) on the newest
        ``holdout`` jobs (not used by the candidate): COD per learned DOF not lower (and not
        below ``min_cod`` where the job moved it); κ at most ``max_condition`` (the training's
        bar); the form sensitivity (Σ|J| per DOF, 4.70) not more than ``worsening`` above
        the trained model's. The held-out displacement is the one the signals neither the
        candidate nor an accepted version relearnt saw (W (F₀ W)⁺ over them): whether the
        estimate Jᵀ Δs follows the pose the rest of the cell sees, on a job not fitted —
        the same reference for both, so a candidate cannot pass by trusting what the model
        in use found changed."""
        if not np.all(np.isfinite(candidate.J)):  # fail closed: nothing else to judge
            return Verdict(False, ["the candidate J is not finite"], {})
        known = self.new | self.changed | set(candidate.excluded)
        reference = self._reference({j for j, s in enumerate(self.signals) if s in known})
        if reference is None:
            return Verdict(False, ["the other signals do not see every learned DOF"], {})
        held = self.jobs[len(self.jobs) - holdout :]
        dS = np.concatenate([j.dS for j in held])
        dR = dS @ reference
        new = _cod(candidate.J[:, self.learned], dS, dR)
        old = _cod(current[:, self.learned], dS, dR)
        k_new, k_old = condition_number(candidate.J), condition_number(self.J0)
        f_new = np.abs(candidate.J[:, self.learned]).sum(axis=0)
        f_old = np.abs(self.J0[:, self.learned]).sum(axis=0)
        s = self.settings
        names = [self.dofs[i] for i in self.learned]
        reasons = []
        # a DOF the held-out job hardly moved has an uninformative COD: judged only
        # against the current model's on the same data
        rms = np.sqrt((dR**2).mean(axis=0))
        moved = rms >= 0.1 * rms.max()
        for dof, a, b, informative in zip(names, new, old, moved, strict=True):
            if not a >= b - s.cod_slack:
                reasons.append(
                    f"held-out COD of {dof} {a:.5f} < {b:.5f} (current) − {s.cod_slack:g}"
                )
            if informative and not a >= s.min_cod:
                reasons.append(f"held-out COD of {dof} {a:.5f} < {s.min_cod}")
        if not k_new <= s.max_condition:
            reasons.append(f"κ {k_new:.3g} > {s.max_condition:g}")
        for dof, a, b in zip(names, f_new, f_old, strict=True):
            if not a <= b * (1 + s.worsening):
                reasons.append(
                    f"form sensitivity of {dof} {a:.3g} > {b:.3g} (trained) + {s.worsening:.0%}"
                )
        figures = {
            "dofs": names,
            "cod": _floats(new),
            "cod_current": _floats(old),
            "condition": float(k_new),
            "condition_trained": float(k_old),
            "form_sensitivity": _floats(f_new),
            "form_sensitivity_trained": _floats(f_old),
            "held_out_pairs": len(dR),
            "measured_without": list(candidate.excluded),
        }
        return Verdict(not reasons, reasons, figures)


def _weighted_without(F: np.ndarray, sigma: np.ndarray, known: np.ndarray) -> np.ndarray:
    """W (F W)⁺ over the known signals, zero rows for the others (4.43, as after a failure)."""
    J = np.zeros(F.T.shape)
    w = 1.0 / sigma[known]
    J[known] = w[:, None] * pinv(F[:, known] * w)
    return J


def _cod(J: np.ndarray, dS: np.ndarray, dR: np.ndarray) -> np.ndarray:
    """COD per DOF (4.49) of Δr = Jᵀ Δs on (ΔR, ΔS), centred per job (so the TSS is about
    each job's mean)."""
    rss = ((dS @ J - dR) ** 2).sum(axis=0)
    tss = (dR**2).sum(axis=0)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(tss > 0, 1.0 - rss / tss, np.nan)


def _floats(values) -> list[float]:
    return [float(v) for v in np.asarray(values, float)]
