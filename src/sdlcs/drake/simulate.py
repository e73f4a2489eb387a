"""A plan checked in Drake's own simulator: the plant as a simulator object, and its Monte Carlo.

:class:`DrakeSimulator` is a discrete ``MultibodyPlant`` (time step ``dt / substeps``)
with Drake's compliant point contact and one of its discrete contact solvers (TAMSI by
default, ``DrakeModel.contact_solver``), the same stiffnesses and friction coefficients as
the LCS (:mod:`sdlcs.drake.build`), and no contact model of ours.
It is a plant object for any harness: :meth:`~DrakeSimulator.reset` sets one sample's
physical parameters (in the contexts of one diagram, built once) and puts the plant at
``x0``; :meth:`~DrakeSimulator.step` holds
``u`` for one LCS step ``dt`` and returns the next state ``[q; v]``.

:func:`evaluate_drake` replays a plan's inputs open loop.  Sample ``i`` draws its numbers
from ``Generator(SFC64(SeedSequence(seed, spawn_key=(DRAKE_STREAM, i))))``: first one
standard normal per uncertain physical parameter (the parameter is ``nominal + std * draw``),
then the additive noise ``w_k`` of each step (``W``'s factor times standard normals, added to
the state after the step, as in eq. (3)).  So the numbers of a sample do not depend on how
many samples or workers there are.  The violation rule is that of the LCP Monte Carlo
(:mod:`sdlcs.evaluation.montecarlo`): an untightened state inequality that fails at its step;
a sample whose simulation fails or leaves the finite numbers counts as a violation.

:class:`DrakePlant` (made by :func:`drake_plant`) is the same simulator as the plant of the
closed-loop harness (:func:`sdlcs.control.closedloop.closed_loop`, ``sdlcs closed-loop
--simulator drake``): the controllers plan with the linearized SDLCS and are stepped in Drake.
"""

from __future__ import annotations

import functools
import logging
import time
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from sdlcs.drake.spec import DrakeModel, require_pydrake
from sdlcs.errors import ModelError, TaskError
from sdlcs.evaluation.montecarlo import Evaluation, RolloutModel, combine, trajectory_stats
from sdlcs.evaluation.parallel import run_units
from sdlcs.plan import Plan

__all__ = ["DrakeSimulator", "evaluate_drake", "DRAKE_STREAM", "sample_parameters", "DrakePlant", "drake_plant"]

log = logging.getLogger(__name__)

#: First spawn key of the replay's random streams (apart from those of the LCP Monte Carlo).
DRAKE_STREAM = 0xD2A6E


@functools.lru_cache(maxsize=8)
def _normals(model_json: str) -> dict[str, np.ndarray]:
    import json

    from sdlcs.drake.lcs import build_system

    return build_system(DrakeModel.from_dict(json.loads(model_json))).normals


def _model_key(model: DrakeModel) -> str:
    import json

    return json.dumps(model.to_dict(), sort_keys=True)


class DrakeSimulator:
    """A discrete Drake plant stepped one LCS step at a time (see the module docstring).

    Parameters
    ----------
    model : DrakeModel
    substeps : int, optional
        Drake steps per LCS step (default ``model.substeps``).
    """

    def __init__(self, model: DrakeModel, substeps: int | None = None) -> None:
        require_pydrake()
        self.model = model
        self.substeps = int(model.substeps if substeps is None else substeps)
        if self.substeps < 1:
            raise ModelError(f"substeps must be a positive integer, got {substeps!r}")
        self._normals = _normals(_model_key(model)) if any(p.kind == "offset" for p in model.parameters) else None
        self._built: Any = None
        self._sim: Any = None

    @property
    def dt(self) -> float:
        """The LCS time step that :meth:`step` advances."""
        return float(self.model.dt)

    def reset(self, x0: Sequence[float], params: Mapping[str, float] | None = None) -> np.ndarray:
        """Build the plant with the parameter values ``params`` (by label; default nominal) and set it to ``x0``."""
        from pydrake.systems.analysis import Simulator

        from sdlcs.drake.build import apply_values, build_plant

        if self._built is None:
            self._built = build_plant(self.model, time_step=self.dt / self.substeps, offsets_normals=self._normals)
            self._sim = Simulator(self._built.diagram, self._built.context)
        b = self._built
        if self.model.parameters:
            apply_values(b, self.model, dict(params or {}))
        nx = b.plant.num_positions() + b.plant.num_velocities()
        x0 = np.asarray(x0, float)
        if x0.shape != (nx,):
            raise ModelError(f"x0 has {x0.size} entries; the plant's state [q; v] has {nx}")
        b.plant.SetPositionsAndVelocities(b.plant_context, x0)
        return self.state

    @property
    def state(self) -> np.ndarray:
        """The current state [q; v]."""
        b = self._built
        return np.array(b.plant.GetPositionsAndVelocities(b.plant_context), float)

    def set_state(self, x: Sequence[float]) -> None:
        """Overwrite the state (for example to add the noise w_k)."""
        b = self._built
        b.plant.SetPositionsAndVelocities(b.plant_context, np.asarray(x, float))

    def step(self, u: Sequence[float]) -> np.ndarray:
        """Hold the input ``u`` for one LCS step and return the next state."""
        if self._built is None:
            raise ModelError("DrakeSimulator.step before reset: call reset(x0) first")
        b = self._built
        full = np.zeros(b.plant.num_actuators())
        u = np.asarray(u, float).ravel()
        if u.size != len(b.actuators):
            raise ModelError(f"u has {u.size} entries; the model has {len(b.actuators)} inputs")
        full[b.actuators] = u
        b.plant.get_actuation_input_port().FixValue(b.plant_context, full)
        # Each step starts at t = 0 and stops half a Drake step before dt, so that exactly
        # ``substeps`` periodic updates (at 0, dt/s, ...) run, whatever the rounding of the times.
        b.context.SetTime(0.0)
        self._sim.Initialize()
        self._sim.AdvanceTo(self.dt * (1.0 - 0.5 / self.substeps))
        return self.state


def sample_parameters(model: DrakeModel, nominal: Mapping[str, float], xi: np.ndarray) -> dict[str, float]:
    """Physical parameter values ``nominal + std * xi`` (one standard normal per parameter)."""
    return {p.label: float(nominal[p.label]) + p.std * float(z) for p, z in zip(model.parameters, xi)}


def _rollouts(args: tuple) -> dict[str, Any]:
    """One chunk of samples (a worker's unit): their trajectories, and which failed."""
    model_d, nominal, u, x0, Lw, seed, ids, substeps = args
    model = DrakeModel.from_dict(model_d)
    sim = DrakeSimulator(model, substeps=substeps)
    N, nx = u.shape[0], x0.size
    xs = np.full((len(ids), N + 1, nx), np.nan)
    failed = np.zeros(len(ids), bool)
    for j, i in enumerate(ids):
        rng = np.random.Generator(np.random.SFC64(np.random.SeedSequence(seed, spawn_key=(DRAKE_STREAM, int(i)))))
        xi = rng.standard_normal(len(model.parameters))
        w = rng.standard_normal((N, Lw.shape[1])) @ Lw.T
        try:
            x = sim.reset(x0, sample_parameters(model, nominal, xi))
            xs[j, 0] = x
            for k in range(N):
                x = sim.step(u[k]) + w[k]
                if not np.all(np.isfinite(x)):
                    raise FloatingPointError("non-finite state")
                sim.set_state(x)
                xs[j, k + 1] = x
        except (RuntimeError, FloatingPointError, ModelError) as exc:
            log.warning("drake replay: sample %d failed at a step (%s); counted as a violation", i,
                        str(exc).splitlines()[0][:200])
            failed[j] = True
    return {"x": xs, "failed": failed}


def evaluate_drake(plan: Plan, model: DrakeModel, samples: int = 100, *, seed: int = 0, confidence: float = 0.95,
                   noise: bool = True, substeps: int | None = None, jobs: int = 1, keep_trajectories: bool = False,
                   nominal: Mapping[str, float] | None = None,
                   progress: Callable[[int, int], None] | None = None) -> Evaluation:
    """Monte Carlo of ``plan`` in Drake's simulator (see the module docstring).

    Parameters
    ----------
    plan : Plan
        A plan for the SDLCS built from ``model`` (same states and inputs).
    model : DrakeModel
    samples : int
    seed : int
    confidence : float
        Level of the Clopper-Pearson interval.
    noise : bool
        Add the plan's system's additive noise w_k (its W) after every step.
    substeps : int, optional
        Drake steps per LCS step (default ``model.substeps``).
    jobs : int
        Worker processes (does not change the numbers).
    keep_trajectories : bool
    nominal : mapping, optional
        Nominal parameter values by label (default: those of :func:`sdlcs.drake.build_system`).
    progress : callable(done, total), optional

    Returns
    -------
    Evaluation
        With ``replay = "drake"``; the LCP diagnostics are zero (no LCP is solved).
    """
    if isinstance(samples, bool) or not isinstance(samples, (int, np.integer)) or samples < 1:
        raise TaskError(f"samples must be a positive integer, got {samples!r}")
    if not 0 < confidence < 1:
        raise TaskError(f"confidence must be in (0, 1), got {confidence!r}")
    require_pydrake()
    system = plan.system
    if nominal is None:
        from sdlcs.drake.lcs import build_system

        ds = build_system(model)
        nominal = ds.nominal
        if ds.system.nx != system.nx or ds.system.nu != system.nu:
            raise ModelError(f"the plan is for a system with nx={system.nx}, nu={system.nu}; the Drake model "
                             f"{model.name!r} has nx={ds.system.nx}, nu={ds.system.nu}")
    rm = RolloutModel.from_plan(plan, "exact")
    Lw = rm.Lw if noise else np.zeros((system.nx, 0))
    ids = np.arange(int(samples))
    chunk = max(1, -(-int(samples) // max(1, 4 * int(jobs))))
    units = [(model.to_dict(), dict(nominal), np.asarray(plan.u, float), np.asarray(plan.task.x0, float), Lw, int(seed),
              ids[i:i + chunk], substeps) for i in range(0, len(ids), chunk)]
    done = [0]

    def arrived(i: int, res: dict[str, Any]) -> None:
        done[0] += len(res["failed"])
        if progress:
            progress(done[0], int(samples))

    t0 = time.perf_counter()
    outs = run_units(_rollouts, units, jobs=int(jobs), on_result=arrived)
    x = np.concatenate([o["x"] for o in outs])
    failed = np.concatenate([o["failed"] for o in outs])
    elapsed = time.perf_counter() - t0
    stats = trajectory_stats(rm, x, failed, keep_trajectories)  # a failed sample's later states stay NaN
    return combine(plan, rm, [stats], int(samples), int(seed), "drake", False, confidence, elapsed,
                   keep_trajectories)


class DrakePlant:
    """Drake's simulator as the plant of the closed-loop harness (:class:`sdlcs.control.closedloop.Plant`).

    Episode ``i`` draws its physical parameters from the stream of sample ``i`` of
    :func:`evaluate_drake` (``SeedSequence(seed, spawn_key=(DRAKE_STREAM, i))``, one standard
    normal per uncertain parameter), so an open-loop controller in this plant sees exactly
    the samples of ``evaluate_drake``'s parameters; the process noise ``w_k`` is the
    harness's own (the Monte Carlo layout of the episode, :class:`EpisodeSample`), added to
    the state after each step as in eq. (3).  The controller measures the Drake state and
    plans with the SDLCS linearized from the same model, so the loop closes over the
    mismatch between the two.

    Parameters
    ----------
    system : SDLCS
        The system the controller plans with (the harness passes it; only its sizes are used).
    model : dict
        ``DrakeModel.to_dict()`` (a dict, so that worker processes can receive it).
    nominal : mapping
        Nominal parameter values by label (:attr:`DrakeSystem.nominal`).
    seed : int
        The seed of the parameter draws (the harness's ``seed``).
    substeps : int, optional
        Drake steps per LCS step (default the model's).
    """

    def __init__(self, system: Any, model: dict[str, Any], nominal: Mapping[str, float], seed: int,
                 substeps: int | None = None) -> None:
        self.model = DrakeModel.from_dict(model)
        self.nominal = dict(nominal)
        self.seed = int(seed)
        self.sim = DrakeSimulator(self.model, substeps=substeps)
        self.nx = int(system.nx)
        self.w: np.ndarray | None = None
        self.k = 0

    def reset(self, x0: np.ndarray, sample: Any) -> np.ndarray:
        """Build the episode's parameters into the plant and put it at ``x0``."""
        rng = np.random.Generator(np.random.SFC64(np.random.SeedSequence(
            self.seed, spawn_key=(DRAKE_STREAM, int(sample.index)))))
        xi = rng.standard_normal(len(self.model.parameters))
        self.w, self.k = np.asarray(sample.w, float), 0
        return self.sim.reset(x0, sample_parameters(self.model, self.nominal, xi))

    def step(self, x: np.ndarray, u: np.ndarray, prefer: np.ndarray | None = None) -> tuple[np.ndarray, bool]:
        """Hold ``u`` for one step from ``x``; a failed or non-finite step returns ``(NaN state, False)``."""
        try:
            self.sim.set_state(x)
            xn = self.sim.step(u)
        except (RuntimeError, ModelError) as exc:
            log.warning("drake closed loop: a step failed (%s); the episode counts as a violation",
                        str(exc).splitlines()[0][:200] if str(exc) else type(exc).__name__)
            return np.full(self.nx, np.nan), False
        if self.w is not None and self.k < self.w.shape[0]:
            xn = xn + self.w[self.k]
        self.k += 1
        return xn, bool(np.all(np.isfinite(xn)))


def drake_plant(model: DrakeModel, seed: int = 0, *, substeps: int | None = None,
                nominal: Mapping[str, float] | None = None) -> Callable[[Any], DrakePlant]:
    """The plant factory of :func:`sdlcs.control.closedloop.closed_loop` for Drake's simulator of ``model``.

    ``closed_loop(system, task, ..., seed=s, plant=drake_plant(model, s))`` runs the
    controllers against Drake instead of the exact LCP (:class:`DrakePlant`); the factory
    can be sent to worker processes (``jobs > 1``) and gives the same numbers for any ``jobs``.
    """
    require_pydrake()
    if nominal is None:
        from sdlcs.drake.lcs import build_system

        nominal = build_system(model).nominal
    return functools.partial(DrakePlant, model=model.to_dict(), nominal=dict(nominal), seed=int(seed),
                             substeps=substeps)
