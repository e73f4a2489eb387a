"""The model: what a user describes before anything is solved.

- :mod:`~sdlcs.model.system`: the SDLCS of eq. (3), :class:`~sdlcs.model.system.SDLCS`;
- :mod:`~sdlcs.model.task`: the task of problem (5)/(14), :class:`~sdlcs.model.task.Task`, and
  the transforms that make new tasks from it (risk splits, sub-tasks of a closed loop);
- :mod:`~sdlcs.model.risk`: Boole splits and Φ⁻¹ margins, eqs. (6)-(12), and Lemma IV.1;
- :mod:`~sdlcs.model.propagation`: covariance propagation, eq. (13);
- :mod:`~sdlcs.model.validate`: the one validation layer of every array a user gives;
- :mod:`~sdlcs.model.preset`: :class:`~sdlcs.model.preset.Preset`, a system and task with the
  paper's reference numbers.

Nothing here imports a solver or the layers above.
"""
