"""Evaluation: what happens to a plan under the true, uncertain dynamics.

- :mod:`~sdlcs.evaluation.kernels`: every numba kernel (the certified LCP enumeration and
  Lemke's method, and the fused Monte Carlo rollout), in one module so that numba's cache,
  which checks only the file a function is defined in, is never stale;
- :mod:`~sdlcs.evaluation.lcp`: the certified LCP solvers (:func:`~sdlcs.evaluation.lcp.solve_lcp`,
  :func:`~sdlcs.evaluation.lcp.solve_lcp_batch`);
- :mod:`~sdlcs.evaluation.step`: one step of the LCS with the exact LCP, shared by the Monte
  Carlo reference path, the closed loop and the ERM rollout;
- :mod:`~sdlcs.evaluation.montecarlo`: Monte Carlo evaluation, :func:`~sdlcs.evaluation.montecarlo.evaluate`;
- :mod:`~sdlcs.evaluation.parallel`: local processes or a Dask cluster, results independent of both.
"""
