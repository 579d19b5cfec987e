"""run_batch (siu3r_core/batch.py): the batch failure policy as a Python call, typed records, no CLI needed."""
import pytest

import siu3r
from siu3r.infer import BatchHooks, SceneJob, run_batch


class _Hooks(BatchHooks):
    def __init__(self):
        self.loads, self.failed = 0, []

    def load(self, build):
        self.loads += 1
        return build()

    def scene_failed(self, failure):
        self.failed.append(failure)


def test_a_bad_scene_is_recorded_and_no_model_loads_when_none_is_left(tmp_path):
    job = SceneJob([tmp_path / "a.jpg", tmp_path / "b.jpg"], tmp_path / "out", [])
    hooks = _Hooks()
    report = run_batch([job], hooks=hooks, describe_error=lambda exc: f"spelled: {exc}")
    assert hooks.loads == 0 and report.exit_code == 2 and report.scenes == []
    doc = report.to_json()
    assert (doc["ok"], doc["errors"], doc["skipped"], doc["processes"]) == (0, 1, 0, 1)
    assert doc["failed"][0]["bad_input"] and doc["failed"][0]["error"].startswith("spelled: ")
    assert "a.jpg" in doc["failed"][0]["error"] and doc["status"][0]["status"] == "failed"
    assert hooks.failed[0].job is job and isinstance(hooks.failed[0].error, siu3r.BadInputError)
    with pytest.raises(siu3r.BadInputError):  # one scene (not a batch): its failure is raised
        run_batch([job], keep_going=False)
    assert not (tmp_path / "out").exists()
