"""Beyond the paper: methods that call the one pipeline (:func:`sdlcs.api.solve_compiled`) many times.

- :mod:`~sdlcs.control.certify`: plans whose violation rate is certified on fresh samples;
- :mod:`~sdlcs.control.modeaware`: the fixed point of mode-aware margins and the binaries;
- :mod:`~sdlcs.control.riskalloc`: iterative risk allocation;
- :mod:`~sdlcs.control.mpc`: chance-constrained contact-implicit MPC with a deadline (``sdlcs.MPC``);
- :mod:`~sdlcs.control.closedloop`: the closed-loop harness (controllers against the exact LCP
  or another plant, with the MPC, the deterministic MPC and the open-loop plans);
- :mod:`~sdlcs.control.sweep`: resumable grids of Δ × methods × seeds, and the table of
  sweep variants (:data:`~sdlcs.control.sweep.VARIANTS`).
"""
