"""IPOPT through CasADi: the backend of the NLP baselines (ERM [13], chance complementarity [14]).

CasADi's wheel ships IPOPT with MUMPS (``pip install 'sdlcs[baselines]'``).  The backend
builds CasADi SX expressions from a solver-neutral :class:`sdlcs.solvers.nlp.NLP` and runs the
Scholtes homotopy: one IPOPT solve per value of the relaxation ``s`` in
``problem.relaxation.schedule``, the first from ``problem.start``, each later one
warm-started from the previous primal and dual point (``warm_start_init_point``).

Status mapping (the status of the **last** homotopy stage decides):

===============================  ==========================================================
IPOPT return status              :class:`~sdlcs.solvers.base.Termination`
===============================  ==========================================================
Solve_Succeeded                  OPTIMAL — a KKT point of the final relaxed NLP to IPOPT's
                                 ``tol``; a *local* optimum (``info["optimality"] = "local"``),
                                 no bound, so ``bound`` and ``gap`` are NaN / inf
Solved_To_Acceptable_Level,      FEASIBLE — converged only to IPOPT's acceptable level;
Feasible_Point_Found             ``info["converged"] = False``
Maximum_WallTime_Exceeded,       TIME_LIMIT_NO_INCUMBENT (no point is returned)
Maximum_CpuTime_Exceeded
Infeasible_Problem_Detected      ERROR — IPOPT converged to a point of *local*
                                 infeasibility; that is not a proof, so not INFEASIBLE
anything else (Maximum_Iterations_Exceeded, Restoration_Failed, ...)   ERROR
===============================  ==========================================================

A non-converged final stage never returns a point (``x is None``); its last iterate is kept
in ``info["last_iterate"]`` for diagnosis.  An intermediate stage that ends with iterations
exhausted or at an acceptable level does not stop the homotopy (the next stage starts from
its last iterate); local infeasibility or a time limit does.  A final point whose relaxed
complementarity exceeds ``s_final + comp_tol`` is reported as ERROR even when IPOPT
succeeded.

``info`` holds ``ipopt_status``, ``iterations`` (total), ``homotopy_steps``, ``homotopy``
(per stage: s, status, iterations, seconds, objective, complementarity residual),
``complementarity_residual`` (``max [λ(ȳ − shift)]_+``), ``natural_residual``
(``max |min(λ, ȳ − shift)|``), ``task_cost`` and ``erm_cost``.  ``SolverResult.nodes`` is the
total number of IPOPT iterations.  IPOPT prints nothing unless ``settings.verbose``;
``settings.options`` are passed to IPOPT by name (e.g. ``{"max_iter": 500}``).
"""

from __future__ import annotations

import glob
import logging
import math
import os
import time
from typing import Any

import numpy as np
import scipy.sparse as sp

from sdlcs.errors import SolverError
from sdlcs.solvers.nlp import NLP
from sdlcs.solvers.base import SolverResult, SolverSettings, Termination, solver_parameters

__all__ = ["IpoptBackend", "IPOPT_DEFAULTS"]

log = logging.getLogger(__name__)

#: IPOPT options used unless ``settings.options`` overrides them.
IPOPT_DEFAULTS: dict[str, Any] = {
    "tol": 1e-8,
    "constr_viol_tol": 1e-9,
    "acceptable_tol": 1e-6,
    "acceptable_constr_viol_tol": 1e-7,
    "max_iter": 3000,
    "linear_solver": "mumps",
}

_WARM = {
    "warm_start_init_point": "yes",
    "warm_start_bound_push": 1e-9,
    "warm_start_bound_frac": 1e-9,
    "warm_start_slack_bound_push": 1e-9,
    "warm_start_slack_bound_frac": 1e-9,
    "warm_start_mult_bound_push": 1e-9,
    "mu_init": 1e-6,
}

_OK = {"Solve_Succeeded": Termination.OPTIMAL, "Solved_To_Acceptable_Level": Termination.FEASIBLE,
       "Feasible_Point_Found": Termination.FEASIBLE}
_TIME = ("Maximum_WallTime_Exceeded", "Maximum_CpuTime_Exceeded")
_CONTINUE = ("Maximum_Iterations_Exceeded", "Solved_To_Acceptable_Level", "Feasible_Point_Found",
             "Restoration_Failed", "Search_Direction_Becomes_Too_Small")


def _dm(A: sp.spmatrix) -> Any:
    import casadi as ca

    A = sp.csc_matrix(A)
    A.sort_indices()
    return ca.DM(ca.Sparsity(A.shape[0], A.shape[1], A.indptr.tolist(), A.indices.tolist()), A.data.tolist())


def _phi_cdf(z: Any) -> Any:
    import casadi as ca

    return 0.5 * (1.0 + ca.erf(z / math.sqrt(2.0)))


class IpoptBackend:
    """NLP backend on IPOPT (through CasADi, which ships IPOPT 3.14 with MUMPS)."""

    name = "ipopt"
    kinds = ("nlp",)
    install_hint = "pip install 'sdlcs[baselines]'  (CasADi, whose wheel ships IPOPT with MUMPS)"

    def available(self) -> bool:
        """Whether CasADi imports and has its IPOPT plugin."""
        try:
            import casadi as ca
        except ImportError:
            return False
        try:
            return bool(ca.has_nlpsol("ipopt"))
        except Exception:  # pragma: no cover - very old CasADi
            return True

    def version(self) -> str:
        """IPOPT's version (from the shipped library's file name) and CasADi's."""
        import casadi as ca

        d = os.path.dirname(ca.__file__)
        ver = ""
        for pat in ("libipopt.so.*.*.*", "libipopt.*.*.*.dylib", "libipopt-*.dll", "ipopt*.dll"):
            hits = sorted(glob.glob(os.path.join(d, pat)))
            for h in hits:
                base = os.path.basename(h)
                digits = [p for p in base.replace("-", ".").split(".") if p.isdigit()]
                if len(digits) >= 3:
                    ver = ".".join(digits[-3:])
                    break
            if ver:
                break
        return f"IPOPT {ver or '(version unknown)'} with MUMPS (CasADi {ca.__version__})"

    def license_state(self) -> str:
        """Open source: IPOPT EPL-2.0, CasADi LGPL-3.0, MUMPS CeCILL-C."""
        return "open source (IPOPT EPL-2.0, CasADi LGPL-3.0, MUMPS CeCILL-C)"

    # ------------------------------------------------------------------ model
    def build(self, prob: NLP, contact: np.ndarray | None = None) -> dict[str, Any]:
        """CasADi expressions and bounds of ``prob``.

        With ``contact`` None: the relaxed model, whose complementarity rows
        ``λ_m (ȳ_m − shift_m) <= s`` get their bound s per homotopy stage.  With a boolean
        array ``contact`` (per pair): the polishing model with the modes fixed — for contact
        pairs ``ȳ_m − shift_m <= 0``, for the other pairs with a complementarity row λ_m = 0.
        """
        import casadi as ca

        if not isinstance(prob, NLP):
            raise SolverError(f"the ipopt backend solves sdlcs.solvers.nlp.NLP problems, got {type(prob).__name__}")
        n = prob.n
        v = ca.SX.sym("v", n)
        P = sp.csc_matrix(prob.P)
        f = 0.0
        if P.nnz:
            f = 0.5 * ca.dot(v, ca.mtimes(_dm(P), v))
        if np.any(prob.q):
            f = f + ca.dot(ca.DM(prob.q), v)
        f = f + float(prob.c)
        sg = prob.sigma
        if sg.S.shape[0]:
            r = ca.mtimes(_dm(sg.S), v) + ca.DM(sg.offset)
            var = ca.DM(sg.const + sg.floor ** 2) + ca.mtimes(_dm(sg.aggregate), r * r)
            sigma = ca.sqrt(var)
        else:
            sigma = ca.DM(np.sqrt(sg.const + sg.floor ** 2))
        lam_all = v[prob.lam_index.tolist()]
        gap_all = v[prob.gap_index.tolist()]

        erm = np.nonzero(prob.erm_weight)[0]
        if erm.size:
            idx = erm.tolist()
            la, mu, s = lam_all[idx], gap_all[idx], sigma[idx]
            z = (la - mu) / s
            cdf = _phi_cdf(z)
            sf = 1.0 - cdf
            pdf = ca.exp(-0.5 * z * z) / math.sqrt(2.0 * math.pi)
            e = la * la * sf + (s * s + mu * mu) * cdf - s * (la + mu) * pdf
            f = f + ca.dot(ca.DM(prob.erm_weight[erm]), e)

        g_parts, lbg, ubg = [], [], []
        if prob.A_eq.shape[0]:
            g_parts.append(ca.mtimes(_dm(prob.A_eq), v))
            lbg.append(prob.b_eq)
            ubg.append(prob.b_eq)
        if prob.A_in.shape[0]:
            g_parts.append(ca.mtimes(_dm(prob.A_in), v))
            lbg.append(np.full(prob.A_in.shape[0], -np.inf))
            ubg.append(prob.b_in)
        nl = np.nonzero(prob.gap_lo_sigma)[0]
        if nl.size:
            idx = nl.tolist()
            g_parts.append(gap_all[idx] - ca.DM(prob.gap_lo_sigma[nl]) * sigma[idx])
            lbg.append(prob.gap_lo[nl])
            ubg.append(np.full(nl.size, np.inf))
        comp = np.nonzero(prob.comp)[0]
        ubx = np.where(np.isfinite(prob.ub), prob.ub, np.inf)
        n_before = int(sum(len(b) for b in lbg))
        if contact is not None:
            free = comp[~contact[comp]]
            ubx[prob.lam_index[free]] = 0.0
            comp = comp[contact[comp]]
        if comp.size:
            idx = comp.tolist()
            shift = ca.DM(prob.comp_shift[comp])
            if np.any(prob.comp_shift_sigma[comp]):
                shift = shift + ca.DM(prob.comp_shift_sigma[comp]) * sigma[idx]
            row = gap_all[idx] - shift
            g_parts.append(row if contact is not None else lam_all[idx] * row)
            lbg.append(np.full(comp.size, -np.inf))
            ubg.append(np.zeros(comp.size))
        g = ca.vertcat(*g_parts) if g_parts else ca.SX(0, 1)
        lbg_a = np.concatenate(lbg) if lbg else np.zeros(0)
        ubg_a = np.concatenate(ubg) if ubg else np.zeros(0)
        comp_rows = np.arange(n_before, n_before + comp.size)
        return {"nlp": {"x": v, "f": f, "g": g}, "lbg": lbg_a, "ubg": ubg_a, "comp_rows": comp_rows,
                "comp_pairs": comp, "lbx": np.where(np.isfinite(prob.lb), prob.lb, -np.inf), "ubx": ubx}

    def _solver(self, model: dict[str, Any], settings: SolverSettings, warm: bool, wall: float | None) -> Any:
        import casadi as ca

        ip = dict(IPOPT_DEFAULTS)
        ip["print_level"] = 5 if settings.verbose else 0
        ip["sb"] = "yes"
        if warm:
            ip.update(_WARM)
        if wall is not None:
            ip["max_wall_time"] = max(float(wall), 1e-3)
        ip.update(solver_parameters(settings.options))
        opts = {"ipopt": ip, "print_time": bool(settings.verbose), "error_on_fail": False, "verbose": False}
        try:
            return ca.nlpsol("sdlcs_ipopt", "ipopt", model["nlp"], opts)
        except RuntimeError as exc:
            raise SolverError(f"IPOPT rejected the model or an option: {exc}") from None

    # ------------------------------------------------------------------ solve
    def solve(self, prob: NLP, settings: SolverSettings) -> SolverResult:
        """Run the homotopy of ``prob.relaxation`` with IPOPT; never raises for non-convergence."""
        version = self.version()
        t0 = time.perf_counter()
        model = self.build(prob)
        schedule = list(prob.relaxation.schedule)
        cold = self._solver(model, settings, warm=False, wall=settings.time_limit)
        warm_solver = None
        if len(schedule) > 1 and settings.time_limit is None:
            warm_solver = self._solver(model, settings, warm=True, wall=None)
        build = time.perf_counter() - t0
        ubg = model["ubg"].copy()
        crow = model["comp_rows"]
        x = np.array(prob.start if prob.start is not None else np.zeros(prob.n), dtype=float)
        x = np.clip(x, model["lbx"], model["ubx"])
        lam_x = lam_g = None
        stages: list[dict[str, Any]] = []
        total_it = 0
        t1 = time.perf_counter()
        status = "Not_Run"
        stop_reason = ""
        for si, s in enumerate(schedule):
            ubg[crow] = s
            if si == 0:
                solver = cold
            elif settings.time_limit is not None:
                remaining = settings.time_limit - (time.perf_counter() - t1)
                if remaining <= 0:
                    status = "Maximum_WallTime_Exceeded"
                    stop_reason = f"the time limit ran out before homotopy stage {si + 1} (s = {s:g})"
                    break
                solver = self._solver(model, settings, warm=True, wall=remaining)
            else:
                solver = warm_solver
            args: dict[str, Any] = {"x0": x, "lbx": model["lbx"], "ubx": model["ubx"], "lbg": model["lbg"], "ubg": ubg}
            if si > 0 and lam_x is not None:
                args["lam_x0"] = lam_x
                args["lam_g0"] = lam_g
            ts = time.perf_counter()
            try:
                out = solver(**args)
            except RuntimeError as exc:
                status = "NonIpopt_Exception_Thrown"
                stop_reason = f"IPOPT raised at stage {si + 1} (s = {s:g}): {exc}"
                break
            st = solver.stats()
            status = str(st.get("return_status", "Unknown"))
            it = int(st.get("iter_count", 0))
            total_it += it
            xs = np.array(out["x"]).ravel()
            ok_num = bool(np.all(np.isfinite(xs)))
            if ok_num:
                x = xs
                lam_x = np.array(out["lam_x"]).ravel()
                lam_g = np.array(out["lam_g"]).ravel()
            stages.append({"s": s, "status": status, "iterations": it, "seconds": time.perf_counter() - ts,
                           "objective": prob.objective(x) if ok_num else float("nan"),
                           "complementarity_residual": prob.complementarity_residual(x) if ok_num else float("nan")})
            log.debug("ipopt stage %d/%d s=%g: %s, %d iterations, objective %.8g", si + 1, len(schedule), s, status,
                      it, stages[-1]["objective"])
            if not ok_num:
                status = "Invalid_Number_Detected"
                stop_reason = f"IPOPT returned non-finite values at stage {si + 1} (s = {s:g})"
                break
            if si < len(schedule) - 1 and status not in _OK and status not in _CONTINUE:
                stop_reason = f"stage {si + 1} of {len(schedule)} (s = {s:g}) ended with {status}"
                break
        final_stage = len(stages) == len(schedule) and not stop_reason
        polish: dict[str, Any] | None = None
        if final_stage and status in _OK and prob.relaxation.polish and lam_g is not None:
            polish, xp = self._polish(prob, settings, model, x, lam_x, lam_g, t1)
            if polish["accepted"]:
                x = xp
            else:
                log.warning("ipopt: polishing with the modes fixed failed (%s); the plan is the relaxed point at "
                            "s = %g and may rely on the relaxation (forces up to s / gap)", polish["reason"],
                            schedule[-1])
        solve_time = time.perf_counter() - t1
        info: dict[str, Any] = {"ipopt_status": status, "iterations": total_it, "homotopy_steps": len(stages),
                                "homotopy_planned": len(schedule), "homotopy": stages, "s_final": schedule[-1],
                                "optimality": "local (KKT point of the relaxed NLP)", "relaxation": prob.relaxation.kind}
        if polish is not None:
            info["polish"] = polish
        if np.all(np.isfinite(x)):
            info.update(complementarity_residual=prob.complementarity_residual(x),
                        natural_residual=prob.natural_residual(x), task_cost=prob.quadratic(x), erm_cost=prob.erm(x),
                        constraint_residuals=prob.residuals(x))
        if final_stage and status in _OK:
            term = _OK[status]
            comp = info["complementarity_residual"]
            allowed = schedule[-1] + prob.relaxation.comp_tol
            if comp > allowed:
                term = Termination.ERROR
                msg = (f"IPOPT {status} at s = {schedule[-1]:g}, but the relaxed complementarity residual "
                       f"{comp:.3g} exceeds s_final + comp_tol = {allowed:.3g}; the point is not a plan")
            else:
                pol = ""
                if polish is not None:
                    pol = ("; modes polished (exact complementarity)" if polish["accepted"] else
                           f"; polishing not accepted ({polish['reason']}), the relaxed point is returned")
                msg = (f"IPOPT {status} after {len(stages)} homotopy stages (s = {schedule[0]:g} -> {schedule[-1]:g}), "
                       f"{total_it} iterations; complementarity residual {comp:.3g}{pol}")
            info["converged"] = term == Termination.OPTIMAL
        else:
            info["converged"] = False
            where = stop_reason or f"the final homotopy stage (s = {schedule[-1]:g}) ended with {status}"
            if status in _TIME:
                term = Termination.TIME_LIMIT_NO_INCUMBENT
                msg = f"IPOPT did not converge within the time limit: {where}"
            elif status == "Infeasible_Problem_Detected":
                term = Termination.ERROR
                msg = (f"IPOPT converged to a point of local infeasibility ({where}); this is not a proof of "
                       f"infeasibility, but no plan was found")
            else:
                term = Termination.ERROR
                msg = f"IPOPT did not converge: {where}"
            info["last_iterate"] = x.copy()
        obj = prob.objective(x) if term.has_plan else float("nan")
        log.info("ipopt: %s (%s), %d iterations in %d stages, %.3f s", term.value, status, total_it, len(stages),
                 solve_time)
        if polish is not None:
            total_it += int(polish.get("iterations", 0))
            info["iterations"] = total_it
        return SolverResult(term, x.copy() if term.has_plan else None, obj, float("nan"), float("inf"), total_it,
                            build, solve_time, self.name, version, message=msg, info=info)

    def _polish(self, prob: NLP, settings: SolverSettings, model: dict[str, Any], x: np.ndarray,
                lam_x: np.ndarray, lam_g: np.ndarray, t_start: float) -> tuple[dict[str, Any], np.ndarray]:
        """Fix the modes identified at the relaxed point and re-solve without complementarity rows.

        First try: a pair is in contact when ``λ_m >= ȳ_m − shift_m`` (the larger of the two is
        the one that is not zero).  If that NLP fails (a Scholtes point can carry "leak" forces
        ``λ ≈ s/gap`` or ``≈ sqrt(s/F_ii)`` that no exact mode supports), a second try also
        frees the pairs with ``λ_m < 10 sqrt(s_final)``.  A polished point is accepted when
        IPOPT succeeds and its complementarity residual is at most ``comp_tol``.
        """
        ts = time.perf_counter()
        sig = prob.sigma.value(x)
        gap = x[prob.gap_index] - prob.comp_shift - prob.comp_shift_sigma * sig
        lam = x[prob.lam_index]
        first = lam >= gap
        tries = [("lambda >= gap", first)]
        second = first & (lam >= 10.0 * math.sqrt(prob.relaxation.s_final))
        if np.any(second[prob.comp] != first[prob.comp]):
            tries.append(("lambda >= gap and lambda >= 10 sqrt(s_final)", second))
        # multipliers: the shared rows keep theirs; a fixed-mode row gets ν_m λ_m from λ_m(ȳ_m − c_m) <= s
        n_shared = int(model["comp_rows"][0]) if model["comp_rows"].size else lam_g.size
        nu_pair = np.zeros(prob.M)
        if model["comp_rows"].size:
            nu_pair[model["comp_pairs"]] = lam_g[model["comp_rows"]]
        rec: dict[str, Any] = {"objective_relaxed": prob.objective(x), "attempts": [], "iterations": 0}
        for rule, contact in tries:
            pm = self.build(prob, contact=contact)
            wall = None
            if settings.time_limit is not None:
                wall = settings.time_limit - (time.perf_counter() - t_start)
                if wall <= 0:
                    rec["attempts"].append({"rule": rule, "status": "no time left"})
                    break
            solver = self._solver(pm, settings, warm=True, wall=wall)
            lg = np.concatenate([lam_g[:n_shared], nu_pair[pm["comp_pairs"]] * lam[pm["comp_pairs"]]])
            x0 = np.clip(x, pm["lbx"], pm["ubx"])
            try:
                out = solver(x0=x0, lam_x0=lam_x, lam_g0=lg, lbx=pm["lbx"], ubx=pm["ubx"], lbg=pm["lbg"],
                             ubg=pm["ubg"])
            except RuntimeError as exc:
                rec["attempts"].append({"rule": rule, "status": f"IPOPT raised: {exc}"})
                continue
            st = solver.stats()
            status = str(st.get("return_status", "Unknown"))
            it = int(st.get("iter_count", 0))
            rec["iterations"] += it
            xp = np.array(out["x"]).ravel()
            att: dict[str, Any] = {"rule": rule, "status": status, "iterations": it,
                                   "n_contact": int(contact[prob.comp].sum())}
            rec["attempts"].append(att)
            if status != "Solve_Succeeded" or not np.all(np.isfinite(xp)):
                continue
            comp = prob.complementarity_residual(xp)
            att.update(objective=prob.objective(xp), complementarity_residual=comp)
            if comp > prob.relaxation.comp_tol:
                continue
            rec.update(accepted=True, reason="", rule=rule, n_contact=att["n_contact"], status=status,
                       objective_polished=att["objective"], complementarity_residual=comp,
                       seconds=time.perf_counter() - ts)
            return rec, xp
        last = rec["attempts"][-1] if rec["attempts"] else {"status": "not run"}
        rec.update(accepted=False, status=last.get("status"), seconds=time.perf_counter() - ts,
                   reason="; ".join(f"{a['rule']}: {a.get('status')}" for a in rec["attempts"]))
        return rec, x
