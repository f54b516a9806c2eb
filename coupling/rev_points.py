"""REV material points: a 3D periodic REV at every Gauss point, trial/commit state.

Each Gauss point g owns a committed :class:`rev.Assembly`. ``evaluate`` maps the trial
plane-strain Voigt strain to the REV's 3×3 tensor, makes the one REV call
(:func:`rev.respond`: restore, deform, relax, tangent), and maps stress and tangent back
to plane-strain Voigt; ``commit`` makes the trial states the committed ones. The farm
(:mod:`coupling.farm`) decides where the REVs live (one process or MPI ranks); this
module is what runs on each block of REVs. The status of a Gauss point is its REV's
:class:`rev.RevStatus` code (0 ok; the nonzero codes name the reason).

Residual only: ``evaluate(strain, tangent=False)`` makes no tangent (``rev.respond`` with
``columns=()``) and returns a NaN tangent; ``form_tangent(strain)`` forms the tangents of
that last evaluation afterwards (the same bits as ``tangent=True`` would have given, its
status TANGENT_FAILED or NON_FINITE where it fails), so a caller pays for a tangent only
where it uses one (:mod:`fem.newton`).

REVs per Gauss point: ``realizations = K`` prepared packings with seeds ``seed + k``;
Gauss point g gets realisation ``g mod K`` (``assignment = "cyclic"``, the default; on a
structured mesh that repeats along rows, a columnar pattern) or one drawn at random from
(seed, g) (``assignment = "random"``: a spatially uncorrelated imperfection, the same on
any number of ranks since each point's draw depends on its own id only). K = 1: one REV
cloned everywhere.
"""
from __future__ import annotations

import numpy as np

from rev.point import DIAGNOSTICS, TANGENTS, RevParams, form_tangent, prepare_realization, \
    pressure_from_stress, respond
from rev.status import RevStatus

from .voigt import PLANE_ROWS, strain_to_tensor, tangent6_to_plane, tensor_to_stress

__all__ = ["DIAGNOSTICS", "TANGENTS", "RevParams", "RevCells", "RevError", "evaluate_rev",
           "prepare_realization", "realization_of", "shared_pool"]


def _plane(r):
    """A :class:`rev.Response` in plane-strain Voigt: (trial, stress (3,), tangent (3,3),
    status, diagnostics, pressure of the trial state)."""
    stress, _ = tensor_to_stress(r.stress)
    return r.trial, stress, tangent6_to_plane(r.tangent), int(r.status), r.diagnostics, \
        r.pressure


def evaluate_rev(committed, strain, params: RevParams, pressure: float | None = None):
    """One Gauss point in plane-strain Voigt: (trial Assembly, stress (3,), tangent (3,3),
    status, diagnostics). ``committed`` is never touched; ``pressure`` is the committed
    state's mean pressure (computed from the state when not given)."""
    return _plane(respond(committed, strain_to_tensor(strain), params, pressure=pressure,
                          columns=PLANE_ROWS))[:5]


def realization_of(g: int, params: RevParams) -> int:
    """The realisation (0 .. K-1) of Gauss point g under ``params.assignment``."""
    K = params.realizations
    if K == 1:
        return 0
    if params.assignment == "random":
        return int(np.random.default_rng([params.seed, 0x7E5E, int(g)]).integers(K))
    return int(g) % K


def shared_pool(comm, params: RevParams, sigma0: float, block) -> tuple[dict, str | None]:
    """The packings this rank's Gauss points need, each prepared once on one rank of
    ``comm`` and broadcast (the preparation is deterministic by seed: the same bits on
    any rank). ``block``: this rank's [lo, hi). The realisations some rank needs, in
    ascending order, are dealt to the ranks in turn; every rank first prepares all of its
    share (the ranks work at once), then each packing is broadcast from its owner.
    Returns (this rank's packings by realisation, the first preparation error of any rank,
    or one of this rank's own, or None). Every rank takes part in every broadcast until an
    error that all of them have received, so none waits forever."""
    import pickle

    rank, size = comm.Get_rank(), comm.Get_size()
    local = {realization_of(g, params) for g in range(*block)}
    needed = sorted(set().union(*comm.allgather(local)))
    owner = {k: i % size for i, k in enumerate(needed)}
    made = {}
    for k in needed:  # phase 1: my share, all ranks at once
        if owner[k] != rank:
            continue
        try:
            made[k] = ("ok", pickle.dumps(prepare_realization(params, k, sigma0),
                                          protocol=pickle.HIGHEST_PROTOCOL))
        except Exception as exc:  # travels to every rank below
            made[k] = ("error", f"rank {rank}: preparing packing {k}: {exc}")
            break  # the rest of my share is not needed: the run stops
    mine, error, own_error = {}, None, None
    for k in needed:  # phase 2: one broadcast per packing, in the same order everywhere
        got = made.get(k, ("skipped", None)) if owner[k] == rank else None
        got = comm.bcast(got, root=owner[k])
        if got[0] == "error":
            error = got[1]
            break  # every rank received this one: all stop here
        if got[0] == "ok" and k in local:
            try:
                mine[k] = pickle.loads(got[1])
            except Exception as exc:  # mine alone: keep taking part in the broadcasts
                own_error = own_error or f"rank {rank}: receiving packing {k}: {exc}"
    return mine, error or own_error


def _reraise_interrupt(exc: Exception) -> None:
    """A KeyboardInterrupt (a second SIGTERM/SIGINT) that reached a compiled kernel's
    caller as another error (numba's 'returned a result with an exception set') is
    raised as the interrupt it is, never as an REV failure."""
    from .cli import interrupted
    if interrupted(exc):
        raise KeyboardInterrupt from exc


class RevError(RuntimeError):
    """An exception inside one REV, with its Gauss-point id."""

    def __init__(self, gauss_id: int, message: str):
        super().__init__(f"REV at Gauss point {gauss_id}: {message}")
        self.gauss_id = gauss_id


class RevCells:
    """The REVs of a contiguous block of Gauss points [lo, hi), resident in one process."""

    def __init__(self, params: RevParams, gauss_ids, sigma0: float, pool=None):
        """``pool``: prepared packings by realisation number, already at hand (the MPI
        farm prepares each once across its ranks, :func:`shared_pool`); the others are
        prepared here."""
        self.params = params
        self.sigma0 = float(sigma0)
        self.gauss_ids = np.asarray(gauss_ids, dtype=np.int64)
        pool = dict(pool or {})
        self.committed = []
        for g in self.gauss_ids:
            k = realization_of(g, params)
            if k not in pool:
                pool[k] = prepare_realization(params, k, sigma0)
            self.committed.append(pool[k].copy())
        self.pool = pool  # the prepared packings (never modified): initial_tangent's
        self.trial = [None] * len(self.committed)
        # the response at the committed strain, returned as is when Newton evaluates the
        # committed state again (its predictor): relaxing an REV a second time from its
        # committed state would not give the committed stress back (an avalanche may be
        # under way), and the residual of a converged step must stay what it was
        self.committed_response = [None] * len(self.committed)
        self.trial_response = [None] * len(self.committed)
        # the 3×3 stress of a trial evaluated without its tangent (None: none pending)
        self.trial_pending = [None] * len(self.committed)
        self.tangents_formed = 0  # REV tangents formed (successfully) by this block: a cost counter
        self._measure_committed()

    def _measure_committed(self) -> None:
        """Stress and mean pressure of every committed state: one force evaluation each,
        at set-up and restart only (later pressures come with each response)."""
        from rev import stress
        sigma = [stress(a) for a in self.committed]
        self.pressure = [pressure_from_stress(s) for s in sigma]
        self.trial_pressure = [None] * len(self.committed)
        self.stress0 = np.array([tensor_to_stress(s)[0] for s in sigma]) \
            if self.committed else np.zeros((0, 3))

    def initial_tangent(self) -> np.ndarray:
        """(n_local, 3, 3) plane-strain tangent of every Gauss point's *prepared* REV — the
        initial stiffness K0 of the viscous strategy of :mod:`fem.stepping`. Always the
        condensed operator (whatever ``params.tangent``), from the prepared packings kept
        since set-up, so a resumed run gets the same bits."""
        from rev.tangent import condensed_tangent
        by_realization = {}
        out = np.zeros((len(self.gauss_ids), 3, 3))
        for i, g in enumerate(self.gauss_ids):
            k = realization_of(g, self.params)
            if k not in by_realization:
                by_realization[k] = tangent6_to_plane(condensed_tangent(self.pool[k]))
            out[i] = by_realization[k]
        return out

    def _point(self, i: int, strain: np.ndarray, tangent: bool = True):
        """(trial, stress, tangent, status, diagnostics, pressure, 3×3 stress or None) of
        local point i; without ``tangent`` the tangent is NaN and the 3×3 stress is what
        :meth:`form_tangent` needs (None when nothing is pending: a cached response)."""
        cached = self.committed_response[i]
        if cached is not None and np.array_equal(cached[0], strain):
            d = dict(cached[4])
            d["dem_steps"] = 0.0
            d["rev_seconds"] = d["tangent_seconds"] = 0.0
            return self.committed[i], cached[1], cached[2], cached[3], d, self.pressure[i], \
                None
        r = respond(self.committed[i], strain_to_tensor(strain), self.params,
                    pressure=self.pressure[i], columns=PLANE_ROWS if tangent else ())
        if tangent and r.status == RevStatus.OK:
            self.tangents_formed += 1
        pending = r.stress if not tangent and r.status == RevStatus.OK else None
        return _plane(r) + (pending,)

    def evaluate(self, strain: np.ndarray, tangent: bool = True):
        """strain (n_local, 3) → stress (n,3), tangent (n,3,3), status (n,), diag {name: (n,)};
        ``tangent=False``: the tangent is NaN (see :meth:`form_tangent`)."""
        n = len(self.committed)
        stress = np.zeros((n, 3))
        tangents = np.zeros((n, 3, 3))
        status = np.zeros(n, np.int64)
        diag = {k: np.zeros(n) for k in DIAGNOSTICS}
        for i in range(n):
            try:
                trial, s, c, st, d, p, pending = self._point(i, strain[i], tangent)
            except Exception as exc:  # an REV bug or bad state: name the Gauss point
                _reraise_interrupt(exc)
                raise RevError(int(self.gauss_ids[i]), f"{type(exc).__name__}: {exc}") from exc
            self.trial[i] = trial
            self.trial_pressure[i] = p
            self.trial_response[i] = (np.array(strain[i], dtype=np.float64), s, c, st, d)
            self.trial_pending[i] = pending
            stress[i], status[i] = s, st
            tangents[i] = c if tangent else np.nan
            for k in DIAGNOSTICS:
                diag[k][i] = d[k]
        return stress, tangents, status, diag

    def form_tangent(self, strain: np.ndarray):
        """The tangents of the last :meth:`evaluate`, formed now where it skipped them:
        tangent (n,3,3), status (n,), diag {name: (n,)} (that evaluation's, with the
        tangent's cost added to ``dem_steps``, ``rev_seconds``, ``tangent_seconds``).

        ``strain`` (n_local, 3) must be that evaluation's (checked: a tangent of another
        state must never be formed by mistake). A Gauss point whose tangent fails gets
        TANGENT_FAILED (or NON_FINITE, or a perturbation probe's status)."""
        n = len(self.committed)
        tangents = np.zeros((n, 3, 3))
        status = np.zeros(n, np.int64)
        diag = {k: np.zeros(n) for k in DIAGNOSTICS}
        for i in range(n):
            response = self.trial_response[i]
            if response is None or not np.array_equal(response[0], strain[i]):
                raise RuntimeError(f"form_tangent() at Gauss point {int(self.gauss_ids[i])}: "
                                   f"not the strain of the last evaluate()")
            e, s, c, st, d = response
            sigma = self.trial_pending[i]
            if sigma is not None:
                try:
                    c6, extra, st, seconds = form_tangent(
                        self.committed[i], self.trial[i], strain_to_tensor(e), sigma,
                        self.params, pressure=self.pressure[i], columns=PLANE_ROWS)
                except Exception as exc:
                    _reraise_interrupt(exc)
                    raise RevError(int(self.gauss_ids[i]),
                                   f"{type(exc).__name__}: {exc}") from exc
                self.tangents_formed += st == RevStatus.OK
                c = tangent6_to_plane(c6)
                st = int(st)
                d = dict(d)
                d["dem_steps"] += float(extra)
                d["rev_seconds"] += seconds
                d["tangent_seconds"] += seconds
                self.trial_response[i] = (e, s, c, st, d)
                self.trial_pending[i] = None
            tangents[i], status[i] = c, st
            for k in DIAGNOSTICS:
                diag[k][i] = d[k]
        return tangents, status, diag

    def commit(self) -> None:
        if any(t is None for t in self.trial):
            raise RuntimeError("commit() before evaluate(): no trial state to commit")
        if any(p is not None for p in self.trial_pending):
            # the committed response is the next step's predictor: it must hold its tangent
            raise RuntimeError("commit() of a state whose tangent was not formed: call "
                               "form_tangent() first")
        self.committed = self.trial
        self.committed_response = self.trial_response
        self.pressure = self.trial_pressure
        self.trial = [None] * len(self.committed)
        self.trial_response = [None] * len(self.committed)
        self.trial_pressure = [None] * len(self.committed)
        self.trial_pending = [None] * len(self.committed)

    def state_dict(self) -> dict:
        out = {}
        for i, (g, a) in enumerate(zip(self.gauss_ids, self.committed)):
            for key, value in a.state_dict().items():
                out[f"rev{int(g)}/{key}"] = value
            cached = self.committed_response[i]
            if cached is not None:
                strain, s, c, st, d = cached
                out[f"rev{int(g)}/response/strain"] = strain
                out[f"rev{int(g)}/response/stress"] = np.asarray(s)
                out[f"rev{int(g)}/response/tangent"] = np.asarray(c)
                out[f"rev{int(g)}/response/status"] = np.asarray(st)
                out[f"rev{int(g)}/response/diagnostics"] = np.array([d[k] for k in DIAGNOSTICS])
        return out

    def load_state_dict(self, state: dict) -> None:
        """Restore the committed REVs from :meth:`state_dict`'s arrays. ValueError naming
        the Gauss point, before anything changes and before any kernel sees them, unless
        each state is a state (:func:`rev.state.check_state_arrays`) of this point's
        prepared packing (the same spheres, bond list and parameters) and each response
        has the shapes of one."""
        from rev import Assembly
        committed, responses = [], []
        for g in self.gauss_ids:
            prefix = f"rev{int(g)}/"
            mine = {k[len(prefix):]: v for k, v in state.items() if k.startswith(prefix)}
            try:
                a = Assembly.from_state_dict(
                    {k: v for k, v in mine.items() if not k.startswith("response/")})
                _check_of_packing(a, self.pool[realization_of(g, self.params)])
                response = _response_of(mine)
            except (KeyError, ValueError, TypeError) as exc:
                raise ValueError(f"checkpoint: the REV state of Gauss point {int(g)} is not "
                                 f"one of this run ({type(exc).__name__}: {exc})") from None
            committed.append(a)
            responses.append(response)
        self.committed = committed
        self.committed_response = responses
        self.trial = [None] * len(self.committed)
        self.trial_response = [None] * len(self.committed)
        self.trial_pending = [None] * len(self.committed)
        self._measure_committed()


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


def _response_of(mine: dict):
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
    return (np.array(out["strain"]), np.array(out["stress"]), np.array(out["tangent"]),
            int(out["status"]), dict(zip(DIAGNOSTICS, out["diagnostics"].tolist())))


def cells_class():
    """The class a farm builds its blocks with: :class:`RevCells`, or the fault-injecting
    test double of :mod:`coupling.faults` when ``FE2DEM_INJECT_FAULT`` is set (read once,
    at set-up; nothing on the evaluate path looks at it)."""
    import os
    if os.environ.get("FE2DEM_INJECT_FAULT"):
        from .faults import FaultyCells
        return FaultyCells
    return RevCells
