"""The notebooks name the run they show relative to the project: notebook 03 printed
``run: /home/.../results/main/run.nc``, this machine's path, into its saved output."""

import jaxdrift.storage.store
from jaxdrift import notebook_data


def test_the_run_is_named_relative_to_the_project(tmp_path, monkeypatch):
    run = tmp_path / "results" / "main" / "run.nc"
    run.parent.mkdir(parents=True)
    run.touch()
    monkeypatch.setattr(jaxdrift.storage.store, "load_dataset", lambda path: {"path": path})
    monkeypatch.setattr(notebook_data, "track_of", lambda ds: None)
    monkeypatch.delenv("JAXDRIFT_RUN", raising=False)
    _, _, source = notebook_data.run_dataset(tmp_path)
    assert source == "results/main/run.nc"
    # a file outside the project stays as it was given
    other = tmp_path.parent / f"{tmp_path.name}_elsewhere.nc"
    other.touch()
    monkeypatch.setenv("JAXDRIFT_RUN", str(other))
    assert notebook_data.run_dataset(tmp_path)[2] == str(other)


def test_a_study_is_named_relative_to_the_project(tmp_path):
    study = tmp_path / "results" / "notebooks" / "quick_study" / "results.nc"
    assert notebook_data.shown_path(study, tmp_path) == "results/notebooks/quick_study/results.nc"
