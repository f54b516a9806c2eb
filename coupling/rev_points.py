"""REV material points: a 3D periodic REV at every Gauss point, its committed and trial state.

Each Gauss point is one :class:`PointState` record (MOOSE's stateful material: old and
current): its committed :class:`Stage` (an :class:`rev.Assembly`, its mean pressure and the
:class:`Response` that brought it there) and, between an evaluation and the next commit, its
trial stage. ``evaluate`` maps the trial plane-strain Voigt strain to the REV's 3×3 tensor,
makes the one REV call (:func:`rev.respond`: restore, deform, relax, tangent) from the
committed stage, and keeps the answer, mapped back to plane-strain Voigt, as the trial
stage; ``commit`` makes every trial stage the committed one. This module is what a block
of REVs does in one process; where the blocks live (one process or MPI ranks) is
:mod:`coupling.farm`'s job, and :class:`coupling.material.RevPoints` is what the FE side
sees. The status of a Gauss point is its REV's :class:`rev.RevStatus` code (0 ok; the
nonzero codes name the reason).

Residual only: ``evaluate(strain, tangent=False)`` makes no tangent (``rev.respond`` with
``columns=()``) and returns a NaN tangent; ``form_tangent(strain)`` forms the tangents of
that last evaluation afterwards (the same bits as ``tangent=True`` would have given, its
status TANGENT_FAILED or NON_FINITE where it fails), so a caller pays for a tangent only
where it uses one (:mod:`fem.newton`).

The committed response is the answer to the committed strain: evaluating that strain again
(Newton's predictor) returns it as it is, without an REV call: relaxing an REV a second
time from its committed state would not give the committed stress back (an avalanche may
be under way), and the residual of a converged step must stay what it was.

The elastic shortcut (``[material] shortcut``; "none", the default, changes no bit and
costs nothing). Most of a localising specimen unloads once its band forms, and an REV that
unloads elastically answers what its committed tangent predicts. With "measure" every
trial strain is still an REV call (the same calls, the same bits as "none"), and each
call's *misfit* — ``‖σ − (σ_A + C_A (ε − ε_A))‖`` [Pa] over the three plane components,
against the linear prediction of the REV state it started from (its *anchor* A: strain,
stress and tangent of the last REV call committed at this point) — is reported
(diagnostic ``shortcut_misfit``; NaN where there is no anchor or the call failed). A call
is *quiet* (diagnostic ``shortcut_quiet``) when its status is OK, it broke no bond and
damaged none (``broken_fraction`` and ``mean_damage`` at most the anchor's), it ends with
no contact sliding (``n_sliding`` = 0: the condensed tangent of a state with sliding
contacts is the loading one, softer than the sticking response of an unloading), its
misfit is ≤ ``shortcut_tolerance``, and so is the *backward* misfit ``‖σ_A − (σ + C (ε_A
− ε))‖`` of its own tangent C (the tangent the shortcut will use must predict the same
increment; where the tangent is formed later, :meth:`RevCells.form_tangent` completes the
verdict). Committing a quiet call verifies the point elastic over a ball centred on the
new anchor, of radius ``ρ`` = ``shortcut_reach`` × the strain increment of that step at
the point (from the state committed before it, Frobenius norm of the tensor; reach 2 by
default: a monotone unloading in equal steps is answered for two steps after each
verifying call); any other committed call sets ρ = 0.

With "unloading" a trial strain is answered by the shortcut — stress ``σ_A + C_A (ε −
ε_A)``, tangent ``C_A``, no REV call (diagnostic ``shortcut`` 1, DEM steps and seconds 0)
— when the point is verified (ρ > 0), the trial strain lies in the ball (‖ε − ε_A‖ ≤ ρ),
it unloads the point (the predicted in-plane shear stress ``sqrt(((σxx − σyy)/2)² +
σxy²)`` does not exceed the anchor's: a strain that loads it may break bonds), fewer than
``shortcut_max_skip`` consecutive steps have been committed on the shortcut, and no REV
call has answered the point since the last commit. So a point switches from the shortcut
to REV calls at most once per step and never back: Newton sees one response function per
point, not a switch it could cycle across; and a strain the shortcut has answered in the
step gets that answer again (a re-evaluated iterate is repeatable). A shortcut answer's
``sigma_zz`` and ``unbalanced`` diagnostics are the anchor's (the plane tangent carries
no zz row) and its ``inertial_number`` is 0 (no loading). A commit on the shortcut keeps
the REV state of the anchor (its next call starts from there; the strain it is asked for
is total). The next REV call at the point, on leaving the ball or on the schedule,
measures the anchor's prediction error at its own strain: its misfit is the reported
estimate of the stress error the committed shortcut states carried (an estimate, not a
bound: it is taken outside the ball, and for a loading call it includes what the loading
broke). Checkpoints hold the anchor, ρ and the count, so a resumed run decides as the
uninterrupted one.

REVs per Gauss point: ``realizations = K`` prepared packings with seeds ``seed + k``;
Gauss point g gets realisation ``g mod K`` (``assignment = "cyclic"``, the default; on a
structured mesh that repeats along rows, a columnar pattern) or one drawn at random from
(seed, g) (``assignment = "random"``: a spatially uncorrelated imperfection, the same on
any number of ranks since each point's draw depends on its own id only). K = 1: one REV
cloned everywhere.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from rev.point import DIAGNOSTICS, TANGENTS, RevParams, form_tangent, prepare_realization, \
    pressure_from_stress, respond
from rev.status import RevStatus

from .voigt import PLANE_ROWS, strain_to_tensor, tangent6_to_plane, tensor_to_stress

__all__ = ["BLOCK_COMMANDS", "DIAGNOSTICS", "SHORTCUT_DIAGNOSTICS", "TANGENTS", "PointState",
           "Response", "RevCells", "RevError", "RevParams", "Stage", "evaluate_rev",
           "prepare_realization", "realization_of"]

#: the diagnostics the elastic shortcut adds (shortcut != "none"; module docstring):
#: ``shortcut`` 1 where the answer is the shortcut's; of the point's last REV call,
#: ``shortcut_quiet`` 1 where it verified the point elastic and ``shortcut_misfit`` [Pa]
SHORTCUT_DIAGNOSTICS = ("shortcut", "shortcut_quiet", "shortcut_misfit")

#: what a block of REVs answers (:class:`RevCells`' methods and its cost counter): the
#: commands a farm passes on to each block
BLOCK_COMMANDS = ("evaluate", "form_tangent", "commit", "initial_stress", "initial_tangent",
                  "state_dict", "load_state_dict", "tangents_formed", "rev_calls")


@dataclass
class Response:
    """One REV call's answer at one Gauss point, in plane-strain Voigt."""

    strain: np.ndarray  # (3,) the total strain it answers
    stress: np.ndarray  # (3,) [Pa]
    tangent: np.ndarray  # (3, 3) [Pa]; NaN while it is to be formed
    status: int  # the RevStatus code (0 ok)
    diagnostics: dict  # name -> float, the names of DIAGNOSTICS
    # the REV's (3, 3) stress of a call made without its tangent, kept to form it
    # (form_tangent); None when the tangent is formed or cannot be (a failed call)
    sigma: np.ndarray | None = None


@dataclass
class Stage:
    """An REV state of one Gauss point and what is known of it."""

    assembly: object  # the rev.Assembly
    pressure: float  # its mean pressure [Pa] (sets the loading rate of the next call)
    response: Response | None  # the call that made it; None: prepared or restored without
    # how the trial stage was made: "call" (an REV call), "cached" (the committed response
    # again, no call) or "shortcut" (the linear prediction of the anchor, no call)
    made_by: str = "call"
    misfit: float = math.nan  # of an REV call against its anchor's prediction [Pa]
    quiet: bool = False  # an REV call that verifies the point elastic (module docstring)


@dataclass
class PointState:
    """One Gauss point: its committed stage (old) and its trial stage (current; None from
    a commit to the next evaluation)."""

    gauss_id: int
    realization: int  # its packing, 0 .. K-1
    committed: Stage
    # (3,) [Pa] the committed state's stress as measured at set-up or restore
    # (RevCells.initial_stress)
    measured_stress: np.ndarray
    trial: Stage | None = None
    # the elastic shortcut (module docstring; unused with shortcut = "none"): the response
    # of the last REV call committed here, the verified radius [-] and the consecutive
    # steps committed on the shortcut since
    anchor: Response | None = None
    radius: float = 0.0
    skipped: int = 0
    called: bool = False  # an REV call answered a trial strain since the last commit
    # the shortcut's answers since the last commit, by the strain's bytes (repeatable)
    answers: dict = dataclasses.field(default_factory=dict)

    def commit(self, shortcut: bool = False, reach: float = 1.0) -> None:
        """The trial stage becomes the committed one; with the shortcut on its record
        follows."""
        trial, self.trial = self.trial, None
        self.called = False
        if not shortcut:  # shortcut = "none"
            self.committed = trial
            return
        self.answers = {}
        before = self.committed
        if trial.made_by == "cached":  # the committed response again: nothing moved
            self.committed = Stage(before.assembly, before.pressure, trial.response,
                                   before.made_by, before.misfit, before.quiet)
            return
        if trial.made_by == "shortcut":  # the REV state stays the anchor's
            self.committed = Stage(before.assembly, before.pressure, trial.response,
                                   "shortcut", trial.misfit, trial.quiet)
            self.skipped += 1
            return
        r = trial.response
        step = _strain_distance(r.strain, before.response.strain) \
            if trial.quiet and before.response is not None else 0.0
        self.radius = reach * step if math.isfinite(step) else 0.0
        self.anchor, self.skipped, self.committed = r, 0, trial


def _strain_distance(a, b) -> float:
    """Frobenius norm of the tensor difference of two plane-strain Voigt strains (γxy)."""
    d = np.asarray(a, dtype=np.float64) - np.asarray(b, dtype=np.float64)
    return float(math.sqrt(d[0] ** 2 + d[1] ** 2 + 0.5 * d[2] ** 2))


def _linear_prediction(anchor: Response, strain) -> np.ndarray:
    """The anchor's stress continued by its tangent to ``strain`` (plane Voigt) [Pa]."""
    return anchor.stress + anchor.tangent @ (np.asarray(strain, dtype=np.float64)
                                             - anchor.strain)


def _plane_shear(stress) -> float:
    """In-plane maximum shear stress sqrt(((σxx − σyy)/2)² + σxy²) [Pa]."""
    return float(math.hypot(0.5 * (stress[0] - stress[1]), stress[2]))


def _stage(r, strain, tangent: bool) -> Stage:
    """The trial stage of :func:`rev.respond`'s answer ``r`` at plane-strain ``strain``."""
    stress, _ = tensor_to_stress(r.stress)
    sigma = r.stress if not tangent and r.status == RevStatus.OK else None
    return Stage(r.trial, r.pressure,
                 Response(np.array(strain, dtype=np.float64), stress,
                          tangent6_to_plane(r.tangent), int(r.status), r.diagnostics, sigma))


def evaluate_rev(committed, strain, params: RevParams, pressure: float | None = None):
    """One Gauss point in plane-strain Voigt: (trial Assembly, stress (3,), tangent (3,3),
    status, diagnostics). ``committed`` is never touched; ``pressure`` is the committed
    state's mean pressure (computed from the state when not given)."""
    stage = _stage(respond(committed, strain_to_tensor(strain), params, pressure=pressure,
                           columns=PLANE_ROWS), strain, tangent=True)
    r = stage.response
    return stage.assembly, r.stress, r.tangent, r.status, r.diagnostics


def realization_of(g: int, params: RevParams) -> int:
    """The realisation (0 .. K-1) of Gauss point g under ``params.assignment``."""
    K = params.realizations
    if K == 1:
        return 0
    if params.assignment == "random":
        return int(np.random.default_rng([params.seed, 0x7E5E, int(g)]).integers(K))
    return int(g) % K


def _no_call(diagnostics: dict) -> dict:
    """A committed state's diagnostics for an answer made without an REV call: its DEM
    steps and seconds 0."""
    d = dict(diagnostics)
    d["dem_steps"] = 0.0
    d["rev_seconds"] = d["tangent_seconds"] = 0.0
    return d


def _reraise_interrupt(exc: Exception) -> None:
    """A KeyboardInterrupt (a second SIGTERM/SIGINT) that reached a compiled kernel's
    caller as another error (numba's 'returned a result with an exception set': the
    interrupt is its cause or context) is raised as the interrupt it is, never as an REV
    failure."""
    seen, cause = set(), exc
    while cause is not None and id(cause) not in seen:
        if isinstance(cause, KeyboardInterrupt):
            raise KeyboardInterrupt from exc
        seen.add(id(cause))
        cause = cause.__cause__ or cause.__context__


class RevError(RuntimeError):
    """An exception inside one REV, with its Gauss-point id."""

    def __init__(self, gauss_id: int, message: str):
        super().__init__(f"REV at Gauss point {gauss_id}: {message}")
        self.gauss_id = gauss_id


class RevCells:
    """The REVs of a contiguous block of Gauss points [lo, hi), resident in one process:
    one :class:`PointState` each (:attr:`points`, in Gauss-point order)."""

    def __init__(self, params: RevParams, gauss_ids, sigma0: float, pool=None):
        """``pool``: prepared packings by realisation number, already at hand (the MPI
        farm prepares each once across its ranks); the others are prepared here."""
        self.params = params
        self.sigma0 = float(sigma0)
        self.gauss_ids = np.asarray(gauss_ids, dtype=np.int64)
        pool = dict(pool or {})
        assemblies, realizations = [], []
        for g in self.gauss_ids:
            k = realization_of(g, params)
            if k not in pool:
                pool[k] = prepare_realization(params, k, sigma0)
            assemblies.append(pool[k].copy())
            realizations.append(k)
        self.pool = pool  # the prepared packings (never modified): initial_tangent's
        self.points = _measured(self.gauss_ids, realizations, assemblies,
                                [None] * len(assemblies))
        self.tangents_formed = 0  # REV tangents formed (successfully) by this block: a cost counter
        self.rev_calls = 0  # REV calls made by this block (trial strains answered by a call)

    def initial_stress(self) -> np.ndarray:
        """(n_local, 3) [Pa]: the committed stress of every Gauss point as measured at
        set-up (the prepared packing) or at the last restore."""
        return np.array([p.measured_stress for p in self.points]) if self.points \
            else np.zeros((0, 3))

    def initial_tangent(self) -> np.ndarray:
        """(n_local, 3, 3) plane-strain tangent of every Gauss point's *prepared* REV — the
        initial stiffness K0 of the viscous strategy of :mod:`fem.stepping`. Always the
        condensed operator (whatever ``params.tangent``), from the prepared packings kept
        since set-up, so a resumed run gets the same bits."""
        from rev.tangent import condensed_tangent
        by_realization = {}
        out = np.zeros((len(self.points), 3, 3))
        for i, p in enumerate(self.points):
            k = p.realization
            if k not in by_realization:
                by_realization[k] = tangent6_to_plane(condensed_tangent(self.pool[k]))
            out[i] = by_realization[k]
        return out

    def trial_of(self, point: PointState, strain: np.ndarray, tangent: bool = True) -> Stage:
        """The trial stage of ``point`` at plane-strain ``strain`` (3,): the committed
        response again at the committed strain (no REV call: its DEM steps and seconds
        read 0), else one REV call from the committed stage; without ``tangent`` its
        tangent is NaN until :meth:`form_tangent`."""
        committed = point.committed
        cached = committed.response
        if cached is not None and np.array_equal(cached.strain, strain):
            return Stage(committed.assembly, committed.pressure,
                         dataclasses.replace(cached, strain=np.array(strain, dtype=np.float64),
                                             diagnostics=_no_call(cached.diagnostics),
                                             sigma=None), made_by="cached",
                         misfit=committed.misfit, quiet=committed.quiet)
        mode = self.params.shortcut
        if mode == "unloading":
            key = np.asarray(strain, dtype=np.float64).tobytes()
            predicted = point.answers.get(key) or self._shortcut(point, strain)
            if predicted is not None:
                point.answers[key] = predicted
                return Stage(committed.assembly, committed.pressure, predicted,
                             made_by="shortcut", misfit=committed.misfit,
                             quiet=committed.quiet)
        r = respond(committed.assembly, strain_to_tensor(strain), self.params,
                    pressure=committed.pressure, columns=PLANE_ROWS if tangent else ())
        self.rev_calls += 1
        point.called = True
        if tangent and r.status == RevStatus.OK:
            self.tangents_formed += 1
        stage = _stage(r, strain, tangent)
        if mode != "none":
            self._verdict(stage, point.anchor)
        return stage

    def _verdict(self, stage: Stage, anchor: Response | None) -> None:
        """The misfit and the quiet verdict of an REV call's ``stage`` against ``anchor``
        (module docstring); the backward test waits for the call's tangent (NaN until
        :meth:`form_tangent`: not quiet until then)."""
        r = stage.response
        if anchor is None or r.status != RevStatus.OK:
            stage.misfit, stage.quiet = math.nan, False
            return
        stage.misfit = float(np.linalg.norm(r.stress - _linear_prediction(anchor, r.strain)))
        backward = float(np.linalg.norm(anchor.stress - _linear_prediction(r, anchor.strain)))
        d, da, tol = r.diagnostics, anchor.diagnostics, self.params.shortcut_tolerance
        stage.quiet = bool(stage.misfit <= tol and backward <= tol
                           and d["broken_fraction"] == da["broken_fraction"]
                           and d["mean_damage"] <= da["mean_damage"]
                           and d["n_sliding"] == 0)

    def _shortcut(self, point: PointState, strain: np.ndarray) -> Response | None:
        """The shortcut's answer at ``strain`` (module docstring), or None where an REV
        call must answer."""
        a = point.anchor
        if a is None or point.called or not point.radius > 0.0 \
                or point.skipped >= self.params.shortcut_max_skip \
                or not _strain_distance(strain, a.strain) <= point.radius:
            return None
        stress = _linear_prediction(a, strain)
        if not _plane_shear(stress) <= _plane_shear(a.stress):
            return None
        d = _no_call(a.diagnostics)
        d["inertial_number"] = 0.0  # no loading (sigma_zz, unbalanced: the anchor's)
        return Response(np.array(strain, dtype=np.float64), stress, a.tangent.copy(),
                        int(RevStatus.OK), d)

    def _failed(self, point: PointState, exc: Exception) -> RevError:
        """An exception inside ``point``'s REV call, named by its Gauss point (an
        interrupt stays one)."""
        _reraise_interrupt(exc)
        return RevError(point.gauss_id, f"{type(exc).__name__}: {exc}")

    def evaluate(self, strain: np.ndarray, tangent: bool = True):
        """strain (n_local, 3) → stress (n,3), tangent (n,3,3), status (n,), diag {name: (n,)};
        ``tangent=False``: the tangent is NaN (see :meth:`form_tangent`)."""
        n = len(self.points)
        stress = np.zeros((n, 3))
        tangents = np.zeros((n, 3, 3))
        status = np.zeros(n, np.int64)
        diag = {k: np.zeros(n) for k in self.diagnostics}
        for i, point in enumerate(self.points):
            try:
                point.trial = self.trial_of(point, strain[i], tangent)
            except Exception as exc:  # an REV bug or bad state: name the Gauss point
                raise self._failed(point, exc) from exc
            r = point.trial.response
            stress[i], status[i] = r.stress, r.status
            tangents[i] = r.tangent if tangent else np.nan
            for k in DIAGNOSTICS:
                diag[k][i] = r.diagnostics[k]
            self._shortcut_diagnostics(diag, i, point)
        return stress, tangents, status, diag

    @property
    def diagnostics(self) -> tuple:
        """The diagnostics this block reports: the REV's (:data:`DIAGNOSTICS`), and with
        the shortcut on :data:`SHORTCUT_DIAGNOSTICS` as well."""
        return DIAGNOSTICS if self.params.shortcut == "none" else \
            DIAGNOSTICS + SHORTCUT_DIAGNOSTICS

    def _shortcut_diagnostics(self, diag: dict, i: int, point: PointState) -> None:
        """Row i of the shortcut's diagnostics (nothing with the shortcut off): whether the
        trial stage is the shortcut's (1) or an answer of the committed state's kind (the
        cached committed answer keeps the committed one's flag), and the misfit of the
        last REV call of the point (this trial's, or the anchor's call's where no call was
        made)."""
        if self.params.shortcut == "none":
            return
        trial = point.trial
        kind = point.committed.made_by if trial.made_by == "cached" else trial.made_by
        diag["shortcut"][i] = 1.0 if kind == "shortcut" else 0.0
        diag["shortcut_quiet"][i] = 1.0 if trial.quiet else 0.0
        diag["shortcut_misfit"][i] = trial.misfit

    def form_tangent(self, strain: np.ndarray):
        """The tangents of the last :meth:`evaluate`, formed now where it skipped them:
        tangent (n,3,3), status (n,), diag {name: (n,)} (that evaluation's, with the
        tangent's cost added to ``dem_steps``, ``rev_seconds``, ``tangent_seconds``).

        ``strain`` (n_local, 3) must be that evaluation's (checked: a tangent of another
        state must never be formed by mistake). A Gauss point whose tangent fails gets
        TANGENT_FAILED (or NON_FINITE, or a perturbation probe's status)."""
        n = len(self.points)
        tangents = np.zeros((n, 3, 3))
        status = np.zeros(n, np.int64)
        diag = {k: np.zeros(n) for k in self.diagnostics}
        for i, point in enumerate(self.points):
            trial = point.trial
            if trial is None or not np.array_equal(trial.response.strain, strain[i]):
                raise RuntimeError(f"form_tangent() at Gauss point {point.gauss_id}: "
                                   f"not the strain of the last evaluate()")
            r = trial.response
            if r.sigma is not None:
                try:
                    c6, extra, st, seconds = form_tangent(
                        point.committed.assembly, trial.assembly, strain_to_tensor(r.strain),
                        r.sigma, self.params, pressure=point.committed.pressure,
                        columns=PLANE_ROWS)
                except Exception as exc:
                    raise self._failed(point, exc) from exc
                self.tangents_formed += st == RevStatus.OK
                d = dict(r.diagnostics)
                d["dem_steps"] += float(extra)
                d["rev_seconds"] += seconds
                d["tangent_seconds"] += seconds
                r = trial.response = dataclasses.replace(
                    r, tangent=tangent6_to_plane(c6), status=int(st), diagnostics=d, sigma=None)
                if self.params.shortcut != "none" and trial.made_by == "call":
                    self._verdict(trial, point.anchor)
            tangents[i], status[i] = r.tangent, r.status
            for k in DIAGNOSTICS:
                diag[k][i] = r.diagnostics[k]
            self._shortcut_diagnostics(diag, i, point)
        return tangents, status, diag

    def commit(self) -> None:
        if any(p.trial is None for p in self.points):
            raise RuntimeError("commit() before evaluate(): no trial state to commit")
        if any(p.trial.response.sigma is not None for p in self.points):
            # the committed response is the next step's predictor: it must hold its tangent
            raise RuntimeError("commit() of a state whose tangent was not formed: call "
                               "form_tangent() first")
        shortcut, reach = self.params.shortcut != "none", self.params.shortcut_reach
        for p in self.points:
            p.commit(shortcut, reach)

    def state_dict(self) -> dict:
        """The committed stages as arrays: ``rev<g>/<array>`` of each REV state and, where
        it has one, ``rev<g>/response/{strain,stress,tangent,status,diagnostics}``."""
        out = {}
        for p in self.points:
            prefix = f"rev{p.gauss_id}/"
            for key, value in p.committed.assembly.state_dict().items():
                out[prefix + key] = value
            if p.committed.response is not None:
                out.update(_response_arrays(prefix + "response/", p.committed.response))
            if self.params.shortcut != "none":
                out.update(_shortcut_state(prefix, p))
        return out

    def load_state_dict(self, state: dict) -> None:
        """Restore the committed REVs from :meth:`state_dict`'s arrays. ValueError naming
        the Gauss point, before anything changes and before any kernel sees them, unless
        each state is a state (:func:`rev.state.check_state_arrays`) of this point's
        prepared packing (the same spheres, bond list and parameters) and each response
        has the shapes of one."""
        from rev import Assembly
        assemblies, responses, shortcuts = [], [], []
        for p in self.points:
            prefix = f"rev{p.gauss_id}/"
            mine = {k[len(prefix):]: v for k, v in state.items() if k.startswith(prefix)}
            try:
                a = Assembly.from_state_dict(
                    {k: v for k, v in mine.items() if not k.startswith("response/")})
                _check_of_packing(a, self.pool[p.realization])
                response = _response_of(mine)
            except (KeyError, ValueError, TypeError) as exc:
                raise ValueError(f"checkpoint: the REV state of Gauss point {p.gauss_id} is "
                                 f"not one of this run ({type(exc).__name__}: {exc})") from None
            assemblies.append(a)
            responses.append(response)
            if self.params.shortcut != "none":
                try:
                    shortcuts.append(_shortcut_of(mine, response))
                except (KeyError, ValueError, TypeError) as exc:
                    raise ValueError(f"checkpoint: the elastic shortcut's state of Gauss "
                                     f"point {p.gauss_id} is not one of this run "
                                     f"({type(exc).__name__}: {exc})") from None
        points = _measured(self.gauss_ids, [p.realization for p in self.points],
                           assemblies, responses)
        for p, record in zip(points, shortcuts):
            (p.committed.made_by, p.committed.misfit, p.committed.quiet, p.anchor, p.radius,
             p.skipped) = record
        self.points = points


def _measured(gauss_ids, realizations, assemblies, responses) -> list[PointState]:
    """The committed point records of these states: their stress and mean pressure
    measured (one force evaluation each, at set-up and restore only; later pressures come
    with each response)."""
    from rev import stress
    points = []
    for g, k, a, r in zip(gauss_ids, realizations, assemblies, responses):
        sigma = stress(a)
        points.append(PointState(int(g), k, Stage(a, pressure_from_stress(sigma), r),
                                 tensor_to_stress(sigma)[0]))
    return points


_STATIC = ("radius", "mass", "inertia", "bond_i", "bond_j", "bond_ref")


def _check_of_packing(a, prepared) -> None:
    """ValueError unless state ``a`` grew from the packing ``prepared``: the same spheres
    and bond list (arrays no loading changes), bit for bit, and the same parameters."""
    for name in _STATIC:
        mine, theirs = getattr(a, name), getattr(prepared, name)
        if mine.shape != theirs.shape or mine.tobytes() != theirs.tobytes():
            raise ValueError(f"'{name}' ({mine.shape[0]} entries) is not the prepared "
                             f"packing's ({theirs.shape[0]} entries)")
    for name in ("particles", "contact", "bonds", "dynamics", "servo"):
        if getattr(a, name) != getattr(prepared, name):
            raise ValueError(f"its {name} parameters are not this run's")
    if a.time_step != prepared.time_step:
        raise ValueError(f"its time step {a.time_step!r} s is not the prepared packing's "
                         f"{prepared.time_step!r} s")


def _shortcut_state(prefix: str, p: PointState) -> dict:
    """The elastic shortcut's record of point ``p`` as arrays under ``prefix``
    (``shortcut/...``): the committed stage's kind and misfit, the anchor response (absent
    before the first committed REV call), ρ and the count."""
    out = {prefix + "shortcut/on_shortcut": np.asarray(int(p.committed.made_by == "shortcut")),
           prefix + "shortcut/misfit": np.asarray(float(p.committed.misfit)),
           prefix + "shortcut/quiet": np.asarray(int(p.committed.quiet)),
           prefix + "shortcut/radius": np.asarray(float(p.radius)),
           prefix + "shortcut/skipped": np.asarray(int(p.skipped))}
    if p.anchor is not None:
        out.update(_response_arrays(prefix + "shortcut/anchor/", p.anchor))
    return out


def _response_arrays(head: str, r: Response) -> dict:
    """A response as the arrays :func:`_response_of` reads back, each name under ``head``:
    ``strain``, ``stress``, ``tangent``, ``status`` and ``diagnostics`` (in the order of
    :data:`DIAGNOSTICS`)."""
    return {head + "strain": r.strain, head + "stress": np.asarray(r.stress),
            head + "tangent": np.asarray(r.tangent), head + "status": np.asarray(r.status),
            head + "diagnostics": np.array([r.diagnostics[k] for k in DIAGNOSTICS])}


def _shortcut_of(mine: dict, response: Response | None) -> tuple:
    """(made_by, misfit, quiet, anchor, radius, skipped) of a point from the arrays of
    :func:`_shortcut_state`; an anchor that is the committed response is that object. A
    state saved with the shortcut off has none of them: the point starts unverified (the
    shortcut switched on by ``fe2dem run --resume DIR --with CASE``)."""
    if not any(k.startswith("shortcut/") for k in mine):
        return "call", math.nan, False, None, 0.0, 0
    flags = {}
    for name in ("on_shortcut", "quiet", "skipped"):
        value = np.asarray(mine[f"shortcut/{name}"])
        if value.shape != () or value.dtype.kind not in "iu":
            raise ValueError(f"'shortcut/{name}' is {value.dtype} {value.shape}, valid is an "
                             f"integer scalar")
        flags[name] = int(value)
    on, quiet, skipped = flags["on_shortcut"], flags["quiet"], flags["skipped"]
    misfit = float(np.asarray(mine["shortcut/misfit"]))
    radius = float(np.asarray(mine["shortcut/radius"]))
    if on not in (0, 1) or quiet not in (0, 1) or not (math.isfinite(radius) and radius >= 0)\
            or skipped < 0:
        raise ValueError(f"on_shortcut {on}, quiet {quiet}, radius {radius!r}, skipped "
                         f"{skipped}: valid are 0 or 1, 0 or 1, finite ≥ 0, ≥ 0")
    head = "shortcut/anchor/"
    anchor = _response_of({"response/" + k[len(head):]: v
                           for k, v in mine.items() if k.startswith(head)})
    if anchor is None and (on or radius > 0):
        raise ValueError("a point on the shortcut or verified has no anchor")
    if anchor is not None and not (np.all(np.isfinite(anchor.stress))
                                   and np.all(np.isfinite(anchor.tangent))):
        raise ValueError("the anchor's stress or tangent is not finite")
    if anchor is not None and response is not None and not on \
            and np.array_equal(anchor.strain, response.strain):
        anchor = response
    return ("shortcut" if on else "call"), misfit, bool(quiet), anchor, radius, skipped


def _response_of(mine: dict) -> Response | None:
    """The committed response held under ``response/`` (None if there is none), its
    arrays checked for their shapes and dtypes."""
    if not any(k.startswith("response/") for k in mine):
        return None
    shapes = {"strain": (3,), "stress": (3,), "tangent": (3, 3), "status": (),
              "diagnostics": (len(DIAGNOSTICS),)}
    out = {}
    for name, shape in shapes.items():
        value = np.asarray(mine[f"response/{name}"])
        kind = "i" if name == "status" else "f"
        if value.shape != shape or value.dtype.kind != kind:
            raise ValueError(f"'response/{name}' is {value.dtype} {value.shape}, valid is "
                             f"{'int' if kind == 'i' else 'float'} {shape}")
        out[name] = value
    if not np.all(np.isfinite(out["strain"])):
        raise ValueError("'response/strain' holds non-finite values")
    return Response(np.array(out["strain"]), np.array(out["stress"]), np.array(out["tangent"]),
                    int(out["status"]), dict(zip(DIAGNOSTICS, out["diagnostics"].tolist())))
