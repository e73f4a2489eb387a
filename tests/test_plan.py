import json
import zipfile

import numpy as np
import pytest

from sdlcs import Plan
from sdlcs.api import plan_from_result
from sdlcs.errors import PlanFileError


def test_roundtrip(tmp_path, solved):
    c, r = solved("dual_manipulators", 0.5)
    plan = plan_from_result(c, r)
    path = plan.save(tmp_path / "p.npz")
    assert (tmp_path / "p.json").exists()
    q = Plan.load(path)
    for k in ("x", "u", "lam", "z", "y", "Sigma_x", "psi", "tightening"):
        np.testing.assert_array_equal(getattr(q, k), getattr(plan, k))
    assert q.objective == plan.objective and q.status == plan.status and q.solver_version == plan.solver_version
    np.testing.assert_array_equal(q.system.F, plan.system.F)
    assert q.system.shared == plan.system.shared
    assert q.task.to_dict() == plan.task.to_dict()
    man = json.loads((tmp_path / "p.json").read_text())
    assert man["library_version"] and man["task"]["delta"] == 0.5
    with np.load(path, allow_pickle=False) as d:  # no pickle anywhere
        assert all(d[k].dtype != object for k in d.files)


def test_incompatible_version_and_corrupt(tmp_path, solved):
    c, r = solved("cartpole", 0.5)
    path = plan_from_result(c, r).save(tmp_path / "p.npz")
    with np.load(path) as d:
        arrays = {k: d[k] for k in d.files}
    man = json.loads(arrays["__manifest__"].tobytes())
    man["format"] = "9.0"
    arrays["__manifest__"] = np.frombuffer(json.dumps(man).encode(), dtype=np.uint8)
    np.savez(tmp_path / "old.npz", **arrays)
    with pytest.raises(PlanFileError, match="format 9.0"):
        Plan.load(tmp_path / "old.npz")
    (tmp_path / "trunc.npz").write_bytes(path.read_bytes()[:100])
    with pytest.raises(PlanFileError, match="not a readable"):
        Plan.load(tmp_path / "trunc.npz")
    with pytest.raises(PlanFileError, match="does not exist"):
        Plan.load(tmp_path / "missing.npz")
