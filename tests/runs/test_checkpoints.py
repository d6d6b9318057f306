"""Checkpoints: saved and loaded, verified where read, with the previous one to fall back
to; damaged, edited or foreign files refused in one line with nothing changed; a write
stopped at any step, or a run killed in its first chunk, leaves a run that resumes to the
same numbers; the best model kept by selection."""

from __future__ import annotations

import json
import os
import re
from pathlib import Path

import jax
import numpy as np
import pytest
from flax import serialization

from hfojax import cli
from hfojax.env.referee import GOAL
from hfojax.errors import RunError
from hfojax.runs import checksums
from hfojax.runs.config_record import read_config
from hfojax.runs.files import (BEST, CHECKPOINT, CHECKSUMS, CONFIG, METRICS, PREVIOUS, exclusive,
                               remove_stale_temps)
from hfojax.runs.metrics import append_metrics
from hfojax.runs.run import Run
from tests.runs.helpers import (checkpoint_iteration, copied, copy_run, damage, dead_pid,
                                one_line_error, quiet, read_rows, snapshot, temp_files, tiny_config)
from tests.tiny_runs import TINY, sets


def test_selection_keeps_the_better_actor_and_the_later_on_a_tie(tmp_path):
    run = Run(tiny_config("ddpg", select_episodes=4), str(tmp_path), 2)
    state = run.fresh_state()
    goals = iter([[2, 1], [1, 1]])  # seed 0: 2/4 then 1/4; seed 1: 1/4 twice (a tie)

    def fake_episodes(keys, params, actor_params):
        outcomes = np.zeros((2, 5), np.int32)
        outcomes[:, GOAL] = next(goals)
        return {"outcomes": outcomes}

    run.selection._select_episodes = fake_episodes
    first = state.exploiter.actor_params
    best, _ = run.selection.select(state, 40, run.selection.fresh(state))
    later = state.replace(exploiter=state.exploiter.replace(
        actor_params=jax.tree.map(lambda x: x + 1.0, first)))
    best, selected = run.selection.select(later, 80, best)
    assert best["iteration"].tolist() == [40, 80]
    assert best["success"].tolist() == [0.5, 0.25]
    assert selected.tolist() == [0.25, 0.25]
    for kept, old in zip(jax.tree.leaves(best["actor_params"]), jax.tree.leaves(first)):
        np.testing.assert_array_equal(kept[0], old[0])
        np.testing.assert_array_equal(kept[1], old[1] + 1.0)


def test_best_written_before_a_lost_checkpoint_resumes_to_the_same_best(tmp_path):
    # A kill between the chunk's best.msgpack and its checkpoint: the resumed run
    # replays that chunk and keeps the same best as an uninterrupted run.
    config, quiet = tiny_config("ddpg"), (lambda _: None)
    full, cut = str(tmp_path / "full"), str(tmp_path / "cut")
    assert Run(config, full, 2).train(log=quiet) == 0
    assert Run(config, cut, 2).train(log=quiet, max_chunks=1) == 0
    first_checkpoint = Path(cut, CHECKPOINT).read_bytes()
    assert Run(config, cut, 2).train(resume=True, log=quiet) == 0
    with open(os.path.join(cut, CHECKPOINT), "wb") as f:
        f.write(first_checkpoint)  # best.msgpack is now a chunk ahead of the checkpoint
    assert Run(config, cut, 2).train(resume=True, log=quiet) == 0
    assert read_rows(cut) == read_rows(full)
    assert Path(cut, BEST).read_bytes() == Path(full, BEST).read_bytes()


def test_saved_run_resumes_from_its_checkpoint(saved_run):
    assert checkpoint_iteration(saved_run) == 40


def test_a_second_trainer_of_a_run_directory_is_refused(saved_run, capsys):
    before = snapshot(saved_run)
    with exclusive(saved_run):  # a first trainer holds it
        with pytest.raises(RunError, match="is being trained by another process"):
            Run.open(saved_run).train(resume=True)
        assert cli.main(["train", "--resume", saved_run]) == 2
        one_line_error(capsys, "is being trained by another process")
    with exclusive(saved_run):  # released when the first one ends
        pass
    assert snapshot(saved_run) == before


def test_a_field_missing_from_an_old_config_json_takes_the_config_default(saved_run, tmp_path):
    # A run made before `select_episodes` existed kept no best model: it reads as 0,
    # the Config default, not as the quick preset's 200.
    run_dir = copy_run(saved_run, str(tmp_path / "old"), names=(CONFIG,))
    meta = json.loads(Path(run_dir, CONFIG).read_text())
    del meta["config"]["select_episodes"]
    with open(os.path.join(run_dir, CONFIG), "w") as f:
        json.dump(meta, f)
    assert read_config(saved_run)[0].select_episodes == 200
    assert read_config(run_dir)[0].select_episodes == 0


def test_a_checkpoint_with_a_retired_state_field_loads(saved_run, tmp_path):
    # Checkpoints from 32e8b5b to 88319a0 hold `explorer_acts` (who played the last step, for
    # the removed Config.explorer_choice); they load without it, the rest unchanged.
    run_dir = copy_run(saved_run, str(tmp_path / "old"))
    path = os.path.join(run_dir, CHECKPOINT)
    raw = serialization.msgpack_restore(Path(path).read_bytes())
    raw["state"]["explorer_acts"] = np.zeros(8, bool)
    with open(path, "wb") as f:
        f.write(serialization.msgpack_serialize(raw))
    config, seeds, seed = read_config(run_dir)
    old, it, _ = Run(config, run_dir, seeds, seed).load()
    new, _, _ = Run(config, saved_run, seeds, seed).load()
    assert it == 40
    for a, b in zip(jax.tree.leaves(old), jax.tree.leaves(new)):
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("damage", ["half", "first bytes", "empty", "garbage", "appended"])
@pytest.mark.parametrize("command", ["train", "evaluate"])
def test_damaged_checkpoint_is_corrupt_or_truncated(damage, command, saved_run, tmp_path,
                                                    capsys):
    run_dir = copy_run(saved_run, str(tmp_path / "run"))
    path = os.path.join(run_dir, CHECKPOINT)
    blob = Path(path).read_bytes()
    new = {"half": blob[: len(blob) // 2], "first bytes": blob[:10], "empty": b"",
           "garbage": bytes(range(256)) * 4, "appended": blob + b"\x00" * 7}[damage]
    Path(path).write_bytes(new)
    before = snapshot(run_dir)
    argv = ["train", "--resume", run_dir] if command == "train" else ["evaluate", run_dir]
    assert cli.main(argv) == 2
    one_line_error(capsys, "corrupt or truncated")
    assert snapshot(run_dir) == before


def test_a_damaged_checkpoint_is_detected_and_the_previous_one_used(checked_run, tmp_path,
                                                                    capsys):
    run_dir = copied(checked_run, tmp_path)
    damage(os.path.join(run_dir, CHECKPOINT))
    assert cli.main(["evaluate", run_dir, "--episodes", "4"]) == 0
    note = one_line_error(capsys, f"{CHECKPOINT} is corrupt or truncated (its SHA-256 is not")
    assert f"using the previous version, {run_dir}/{PREVIOUS[CHECKPOINT]} (iteration 40)" in note
    assert json.loads(Path(run_dir, "evaluation.json").read_text())["iteration"] == 40
    # a resume goes on from the previous one, and to the numbers of the run undamaged
    logs = []
    assert Run.open(run_dir).train(resume=True, log=logs.append) == 0
    assert [line for line in logs if "corrupt" in line] == [note.removeprefix("hfojax: ")]
    assert f"resuming {run_dir} at iteration 40" in logs
    assert read_rows(run_dir) == read_rows(checked_run)
    assert Path(run_dir, BEST).read_bytes() == Path(checked_run, BEST).read_bytes()
    for name in (CHECKPOINT, PREVIOUS[CHECKPOINT]):  # the damaged one was never kept
        assert Path(run_dir, name).read_bytes() == Path(checked_run, name).read_bytes()
    assert checkpoint_iteration(run_dir) == 80


@pytest.mark.parametrize("step", [0, 1, 2, 3])
def test_a_write_stopped_at_any_step_leaves_a_verified_version(step, tmp_path, monkeypatch):
    """A checkpoint's write, stopped before its `step`-th rename (3: not stopped): the
    checksums' record, the last good one's link as the previous, the new one's rename."""
    files = checksums.CheckedFiles(str(tmp_path))
    for i, data in enumerate((b"one", b"two")):
        files.write(CHECKPOINT, data, {"iteration": i})
    renames, real = [], os.replace

    def replace(src, dst):
        if len(renames) == step:
            raise KeyboardInterrupt  # a second Ctrl-C there (a kill -9 leaves the temp file)
        renames.append(dst)
        real(src, dst)

    monkeypatch.setattr(os, "replace", replace)
    if step < 3:
        with pytest.raises(KeyboardInterrupt):
            files.write(CHECKPOINT, b"three", {"iteration": 2})
    else:
        files.write(CHECKPOINT, b"three", {"iteration": 2})
    monkeypatch.setattr(os, "replace", real)
    assert not temp_files(tmp_path)
    reader = checksums.CheckedFiles(str(tmp_path))
    data, record, verified = reader.read(CHECKPOINT, quiet)
    assert verified and data == (b"three" if step == 3 else b"two")
    os.remove(tmp_path / CHECKPOINT)  # the latest lost: its previous is good too
    logs = []
    data, _, verified = checksums.CheckedFiles(str(tmp_path)).read(CHECKPOINT, logs.append)
    assert verified and data == (b"two" if step == 3 else b"one" if step < 2 else b"two")
    assert logs and "is missing; using the previous version" in logs[0]


def test_without_a_good_checkpoint_left_it_is_one_line_and_nothing_changes(checked_run,
                                                                          tmp_path, capsys):
    run_dir = copied(checked_run, tmp_path)
    for name in (CHECKPOINT, PREVIOUS[CHECKPOINT]):
        damage(os.path.join(run_dir, name))
    before = snapshot(run_dir)
    for argv in (["evaluate", run_dir], ["train", "--resume", run_dir]):
        assert cli.main(argv) == 2
        one_line_error(capsys, "corrupt or truncated (its SHA-256 is not the one recorded when "
                               "it was written), and no verified earlier version is left")
    assert snapshot(run_dir) == before


def test_a_damaged_best_model_falls_back_to_the_previous_one(checked_run, tmp_path, capsys):
    run_dir = copied(checked_run, tmp_path)
    damage(os.path.join(run_dir, BEST), size=64)
    assert cli.main(["evaluate", run_dir, "--episodes", "4", "--model", "best"]) == 0
    one_line_error(capsys, f"using the previous version, {run_dir}/{PREVIOUS[BEST]} "
                           f"(iteration 40)")
    assert json.loads(Path(run_dir, "evaluation_best.json").read_text())["iteration"] == 40


def test_a_run_directory_written_before_checksums_loads_and_says_so_once(checked_run,
                                                                         tmp_path):
    run_dir = copied(checked_run, tmp_path)
    for name in (CHECKSUMS, *PREVIOUS.values()):
        os.remove(os.path.join(run_dir, name))
    logs = []  # a resume at its end reads the checkpoint and the best model, trains nothing
    assert Run.open(run_dir).train(resume=True, log=logs.append) == 0
    notes = [line for line in logs if "no checksum" in line]
    assert notes == [f"note: {run_dir} was written by an earlier hfojax: its checkpoints carry "
                     f"no checksum and are read unverified (the next ones will carry one)"]
    assert f"resuming {run_dir} at iteration 80" in logs


@pytest.mark.parametrize("field, value, needle", [
    ("n_envs", 16, "n_envs: 8 -> 16"), ("seeds", 3, "seeds: 2 -> 3"),
    ("gamma", 0.5, "gamma: 0.99 -> 0.5")])
def test_a_config_json_edited_against_its_checkpoint_names_the_field(field, value, needle,
                                                                     checked_run, tmp_path,
                                                                     capsys):
    run_dir = copied(checked_run, tmp_path)
    meta = json.loads(Path(run_dir, CONFIG).read_text())
    (meta if field == "seeds" else meta["config"])[field] = value
    Path(run_dir, CONFIG).write_text(json.dumps(meta))
    before = snapshot(run_dir)
    for argv in (["evaluate", run_dir], ["train", "--resume", run_dir]):
        assert cli.main(argv) == 2
        line = one_line_error(capsys, needle)
        assert "corrupt" not in line and "was it edited?" in line
    assert snapshot(run_dir) == before


def test_a_checkpoint_the_disk_gives_back_otherwise_is_refused_the_last_kept(checked_run,
                                                                             tmp_path,
                                                                             monkeypatch):
    run_dir = copied(checked_run, tmp_path)
    run = Run.open(run_dir)
    state, it, first_goal = run.load(log=quiet)
    before = snapshot(run_dir)
    monkeypatch.setattr(checksums, "holds", lambda path, parts: False)
    with pytest.raises(RunError, match="the disk gave back other bytes than were written"):
        run.save(state, it + 40, first_goal)
    assert snapshot(run_dir) == before and not temp_files(run_dir)


def test_a_failed_write_leaves_no_temp_file(checked_run, tmp_path, capsys, monkeypatch):
    run_dir = copied(checked_run, tmp_path)

    def no_rename(src, dst):
        raise OSError(f"rename {src} failed")

    monkeypatch.setattr(os, "replace", no_rename)
    assert cli.main(["evaluate", run_dir, "--episodes", "4"]) == 2
    one_line_error(capsys, "evaluation.json.tmp")
    assert not temp_files(run_dir) and not os.path.exists(os.path.join(run_dir,
                                                                       "evaluation.json"))


def test_a_killed_writes_temp_files_are_removed_a_live_ones_kept(tmp_path):
    dead = dead_pid()
    names = [f"{CHECKPOINT}.tmp{dead}", f"evaluation.json.tmp{dead}", f"{BEST}.tmp",
             f"{METRICS}.tmp{os.getpid()}", f"notes.txt.tmp{dead}"]
    for name in names:
        (tmp_path / name).write_bytes(b"x")
    assert remove_stale_temps(str(tmp_path)) == sorted(names[:3])
    assert sorted(os.listdir(tmp_path)) == sorted(names[3:])


def test_a_run_killed_in_its_first_chunk_resumes_from_its_config(checked_run, tmp_path,
                                                                 capsys):
    """Killed after the first chunk's metrics, before its checkpoint, inside its write:
    --out refuses the directory, --resume trains it from iteration 0, to the numbers of a
    run never killed, and leaves no temp file."""
    run_dir = str(tmp_path / "run")
    run = Run(tiny_config("ddpg"), run_dir, 2)
    run.write_config()
    append_metrics(os.path.join(run_dir, METRICS), read_rows(checked_run, drop=())[:2])
    dead = dead_pid()
    Path(run_dir, f"{CHECKPOINT}.tmp{dead}").write_bytes(b"\0" * 1000)
    assert cli.main(["train", "--out", run_dir, *sets(TINY)]) == 2
    one_line_error(capsys, f"already holds a run; use --resume {run_dir}")
    assert cli.main(["train", "--resume", run_dir]) == 0
    out = capsys.readouterr().out
    assert f"{run_dir} has no checkpoint yet (it stopped in its first chunk): training it " \
           f"from iteration 0" in out
    assert f"removed {CHECKPOINT}.tmp{dead} from {run_dir}" in out
    assert re.search(r"compiling the training program \(2 seed\(s\) x 8 environments, 40 "
                     r"iterations a chunk\)\.\.\.\ncompiled in \d+\.\d s\n", out), out
    assert read_rows(run_dir) == read_rows(checked_run)
    assert not temp_files(run_dir)
    assert Path(run_dir, CHECKPOINT).read_bytes() == Path(checked_run, CHECKPOINT).read_bytes()
