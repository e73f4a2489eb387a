"""Files: system files (TOML, :mod:`sdlcs.io.files`), the ``.npz`` + JSON format of plans and
evaluations (:mod:`sdlcs.io.npz`), and the machine description that benchmark and sweep
results carry (:mod:`sdlcs.io.machine`)."""
