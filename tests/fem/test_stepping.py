"""Step control: cuts, growth, the minimum-increment stop, material requests; records."""
import csv

import meshio
import numpy as np
import pytest

from fem import (DamageParams, DeviatoricDamage, ElasticParams, LinearElastic, LoadProgram,
                 NewtonOptions, Reason, Status, StepOptions, biaxial_mesh, biaxial_problem,
                 run_steps)
from fem.output import XdmfSeries
from fem.records import CsvRecorder

S3 = 20e6


def softening_specimen(**params):
    problem = biaxial_problem(biaxial_mesh(0.05, 0.1, 3, 6), "Q1", S3, "smooth")
    material = DeviatoricDamage(DamageParams(1e9, 0.25, 1e-3, 3e-3, **params), problem.n_points,
                                initial_stress=[-S3, -S3, 0.0])
    return problem, material


class Attempts:
    def __init__(self):
        self.rows = []
        self.damage = []

    def on_attempt(self, row):
        self.rows.append(row)

    def on_step(self, record, state):
        self.damage.append(state.diagnostics.get("damage"))


def test_too_large_step_is_cut_and_the_target_still_reached():
    program = LoadProgram([-0.006])
    problem, material = softening_specimen()
    fine = run_steps(problem, material, program, StepOptions(2.5e-4, 1e-7, 2.5e-4),
                     NewtonOptions(rtol=1e-12))
    problem, material = softening_specimen()
    log = Attempts()
    coarse = run_steps(problem, material, program, StepOptions(0.006, 1e-7),
                       NewtonOptions(rtol=1e-12, max_iterations=4), observers=[log])
    assert fine.completed and coarse.completed
    assert log.rows[0]["reason"] == "DIVERGED_MAX_IT" and not log.rows[0]["committed"]
    assert sum(r["cuts"] for r in coarse.steps) > 0
    assert coarse.steps[-1]["load"] == pytest.approx(-0.006, rel=1e-14)
    assert len(coarse.steps) < len(fine.steps)  # it grew again after the cuts
    # monotonic loading of a homogeneous specimen: the end state is path independent
    assert coarse.steps[-1]["top_reaction"] == pytest.approx(fine.steps[-1]["top_reaction"], rel=1e-9)
    assert log.damage[-1].max() > 0.5


class FailsBeyond(LinearElastic):
    """An 'REV' that fails when an increment is too large, or beyond an absolute strain."""

    def __init__(self, *args, max_increment=np.inf, max_strain=np.inf, **kwargs):
        super().__init__(*args, **kwargs)
        self.max_increment, self.max_strain = max_increment, max_strain
        self.committed = np.zeros((self.n_points, 3))
        self.trial = self.committed

    def evaluate(self, strain):
        stress, tangent, status, diag = super().evaluate(strain)
        self.trial = strain.copy()
        bad = (np.abs(strain - self.committed).max(axis=1) > self.max_increment) | \
              (np.abs(strain).max(axis=1) > self.max_strain)
        return stress, tangent, np.where(bad, Status.FAILED, status), diag

    def commit(self):
        self.committed = self.trial


def elastic_specimen(**limits):
    problem = biaxial_problem(biaxial_mesh(0.05, 0.1, 2, 4), "Q1", S3, "smooth")
    return problem, FailsBeyond(ElasticParams(1e9, 0.25), problem.n_points,
                                initial_stress=[-S3, -S3, 0.0], **limits)


def test_material_failure_leads_to_a_cut_not_a_crash():
    problem, material = elastic_specimen(max_increment=1.1e-3)
    log = Attempts()
    result = run_steps(problem, material, LoadProgram([-0.004]), StepOptions(4e-3, 1e-6),
                       observers=[log])
    assert result.completed
    reasons = [r["reason"] for r in log.rows]
    assert reasons[0] == "DIVERGED_MATERIAL_FAILURE"
    # the attempt names the first failed Gauss point and the material's reason
    assert log.rows[0]["failure"].startswith("gauss point 0: status 1 (+")
    assert all(r["failure"] == "" for r in log.rows if r["committed"])
    assert all(r["increment"] <= 1.1e-3 for r in log.rows if r["committed"])
    assert result.steps[-1]["load"] == pytest.approx(-0.004)


def test_run_stops_cleanly_at_the_minimum_increment(tmp_path):
    problem, material = elastic_specimen(max_strain=2.2e-3)
    with CsvRecorder(tmp_path / "newton.csv", tmp_path / "steps.csv") as rec, \
            XdmfSeries(tmp_path / "f.xdmf", problem) as xdmf:
        result = run_steps(problem, material, LoadProgram([-0.01]),
                           StepOptions(1e-3, 2.5e-4, grow_factor=1.0), observers=[rec, xdmf])
    assert not result.completed
    assert result.reason == Reason.DIVERGED_MATERIAL_FAILURE
    assert "minimum increment" in result.message
    assert "(gauss point 0: status 1 (+" in result.message
    # the failed step is not committed; every committed one is on disk
    loads = [r["load"] for r in result.steps]
    assert -2.2e-3 <= loads[-1] < -2.2e-3 + 2.5e-4  # within a minimum increment of failure
    with open(tmp_path / "steps.csv") as f:
        rows = list(csv.DictReader(f))
    assert [float(r["load"]) for r in rows] == pytest.approx(loads, rel=1e-15)
    with meshio.xdmf.TimeSeriesReader(tmp_path / "f.xdmf") as reader:
        points, cells = reader.read_points_cells()
        assert reader.num_steps == len(loads)
        t, point_data, cell_data = reader.read_data(reader.num_steps - 1)
    top = problem.assembler.basis.mesh.p[1] > 0.1 - 1e-12
    np.testing.assert_allclose(point_data["displacement"][top, 1], loads[-1] * 0.1, rtol=1e-12)
    assert cell_data["stress"][0].shape == (problem.assembler.n_elements, 6)  # Tensor6
    with open(tmp_path / "newton.csv") as f:
        newton_rows = list(csv.DictReader(f))
    assert {"residual_norm", "relative_residual", "increment_norm", "t_material",
            "t_assembly_solve"} <= set(newton_rows[0])


def test_material_may_ask_for_a_smaller_step():
    problem, material = softening_specimen(max_damage_increment=0.05)
    log = Attempts()
    result = run_steps(problem, material, LoadProgram([-0.005]), StepOptions(2e-3, 1e-6),
                       observers=[log])
    assert result.completed
    growth = np.diff(np.array([d.max() for d in log.damage]))
    assert growth.max() <= 0.05 * (1 + 1e-9)
    assert any(r["material_step_factor"] < 1 and not r["committed"] for r in log.rows)


def test_program_targets_are_hit_exactly_including_unloading():
    problem, material = elastic_specimen()
    program = LoadProgram([-0.003, -0.001, -0.0025])
    result = run_steps(problem, material, program, StepOptions(7e-4, 1e-6, grow_factor=1.0))
    loads = [r["load"] for r in result.steps]
    for target in program.targets:
        assert min(abs(x - target) for x in loads) < 1e-15
    assert program.duration == pytest.approx(0.003 + 0.002 + 0.0015)


def test_step_options_are_checked():
    with pytest.raises(ValueError, match="cut_factor"):
        StepOptions(1e-3, 1e-6, cut_factor=1.0)
    with pytest.raises(ValueError, match="min_increment"):
        StepOptions(1e-3, 1e-2)


def test_messages_name_the_load_and_state_the_load_not_the_path_length():
    """A turning program (compress, unload, compress): its time (the path length) is not
    its load; every message says the load by the program's name, and where in the
    program it stands."""
    problem = biaxial_problem(biaxial_mesh(0.05, 0.1, 1, 2), "Q1", S3, "smooth")
    material = LinearElastic(ElasticParams(1e9, 0.25), problem.n_points,
                             initial_stress=[-S3, -S3, 0.0])
    program = LoadProgram([-2e-3, -1e-3, -3e-3], name="axial strain")
    done = run_steps(problem, material, program, StepOptions(1e-3, 1e-6, 1e-3),
                     NewtonOptions(rtol=1e-10))
    assert done.completed
    assert done.message == f"completed: {len(done.steps) - 1} steps to axial strain -0.003"

    class StopAfter:
        def on_commit(self, ctrl):
            return "asked" if ctrl["step"] == 3 else None  # t = 3e-3 of 5e-3, on the way back

    material = LinearElastic(ElasticParams(1e9, 0.25), problem.n_points,
                             initial_stress=[-S3, -S3, 0.0])
    stopped = run_steps(problem, material, program, StepOptions(1e-3, 1e-6, 1e-3),
                        NewtonOptions(rtol=1e-10), observers=[StopAfter()])
    assert stopped.interrupted == "asked"
    assert "after step 3 (axial strain -0.001, 60 % of the load program)" in stopped.message
    assert "time" not in stopped.message and "time" not in done.message
    with pytest.raises(ValueError, match="name = ''"):
        LoadProgram([-1e-3], name="")


def _increments(steps):
    return [b["time"] - a["time"] for a, b in zip(steps[:-1], steps[1:])]


def test_grow_after_k_uncut_steps_even_when_no_step_is_easy():
    """easy_iterations = 1 (the softening steps of this specimen take 3-4 iterations):
    after its cuts the increment does not grow again until the specimen is elastic-like
    again, unless grow_after = 2, which grows it by grow_factor after every two uncut steps
    at one increment — and the end state is the same (a homogeneous specimen under
    monotonic load is path independent)."""
    program = LoadProgram([-0.012])
    runs = {}
    for k in (0, 2):
        problem, material = softening_specimen()
        runs[k] = run_steps(problem, material, program,
                            StepOptions(0.006, 1e-7, easy_iterations=1, grow_after=k),
                            NewtonOptions(rtol=1e-12, max_iterations=4))
        assert runs[k].completed, runs[k].message
    for k, run in runs.items():
        steps, inc = run.steps, _increments(run.steps)
        calm_growths = 0
        for i in range(1, len(inc) - 1):  # inc[i]: record i + 1; the last one is clipped
            if inc[i] <= inc[i - 1] * (1 + 1e-9):
                continue
            assert inc[i] == pytest.approx(1.5 * inc[i - 1], rel=1e-12)
            if steps[i]["iterations"] <= 1:
                continue  # grown by the easy rule
            # grown without an easy step: only grow_after does that, after two uncut
            # steps (records i and i - 1) at one increment
            assert k == 2, (k, i)
            assert i >= 2 and inc[i - 2] == pytest.approx(inc[i - 1], rel=1e-12)
            assert steps[i]["cuts"] == 0 and steps[i - 1]["cuts"] == 0
            calm_growths += 1
        assert calm_growths >= (2 if k else 0)
    assert len(runs[2].steps) < len(runs[0].steps)
    assert runs[2].steps[-1]["top_reaction"] == pytest.approx(
        runs[0].steps[-1]["top_reaction"], rel=1e-9)


def test_calm_steps_reads_the_records():
    from fem.stepping import calm_steps
    recs = [dict(time=0.0, cuts=0)]
    for t, c in ((1e-3, 0), (1.5e-3, 1), (2e-3, 0), (2.5e-3, 0), (3e-3, 0)):
        recs.append(dict(time=t, cuts=c))
    assert calm_steps(recs, 5e-4, 10) == 3   # the cut step ends the run of calm steps
    assert calm_steps(recs, 5e-4, 2) == 2    # at most the limit
    assert calm_steps(recs, 1e-3, 10) == 0   # another increment
    assert calm_steps(recs[:2], 1e-3, 10) == 1  # step 0 never counts
    with pytest.raises(ValueError, match="grow_after"):
        StepOptions(1e-3, 1e-6, grow_after=-1)


def test_a_run_resumed_between_calm_steps_grows_where_the_uninterrupted_one_does():
    """grow_after reads its count from the records: stopped one calm step after the cuts
    (the count at 1 of 2) and resumed, the run takes the same increments bit for bit."""
    program = LoadProgram([-0.012])
    opts = StepOptions(0.006, 1e-7, easy_iterations=1, grow_after=2)
    newton = NewtonOptions(rtol=1e-12, max_iterations=4)
    problem, material = softening_specimen()
    full = run_steps(problem, material, program, opts, newton)
    cut = next(r["step"] for r in full.steps[1:] if r["cuts"])
    stop_at = next(r["step"] for r in full.steps[cut + 1:] if r["cuts"] == 0)

    class StopAt:
        def on_commit(self, ctrl):
            if ctrl["step"] == stop_at:
                self.ctrl, self.state = ctrl, material.state_dict()
                return "test stop"

    stop = StopAt()
    problem, material = softening_specimen()
    part = run_steps(problem, material, program, opts, newton, [stop])
    assert part.interrupted == "test stop"
    problem, material = softening_specimen()
    material.load_state_dict(stop.state)
    rest = run_steps(problem, material, program, opts, newton, start=stop.ctrl)
    assert rest.completed
    assert [r["time"] for r in rest.steps] == [r["time"] for r in full.steps]
    assert rest.u.tobytes() == full.u.tobytes()
