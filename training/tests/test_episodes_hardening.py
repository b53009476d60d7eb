"""Issue 20 (Hardening), Python side of the episode CSV: unknown columns ignored unread,
duplicated known columns refused, angles wrapped, no fixed temporary name, regular files only."""

from __future__ import annotations

import math
import os

import numpy as np
import pytest

from ustar_train.episodes import Episode, EpisodeFormatError, read_episodes, write_episodes


def _episode(n: int = 5) -> Episode:
    t = np.arange(n) * 0.02
    x = np.zeros((n, 12))
    x[:, 0] = 50.0
    return Episode(id=1, split="id_test", t=t, u=np.zeros((n, 4)), w=np.zeros((n, 3)),
                   obs_mask=np.zeros(n, dtype=np.int8), x=x, y=np.full((n, 12), np.nan),
                   extra={"pn_direct": np.arange(n, dtype=float)})


def _add_columns(path, head: str, cell: str) -> None:
    lines = path.read_text().splitlines()
    path.write_text("\n".join([lines[0] + head] + [line + cell for line in lines[1:]]) + "\n")


def test_unknown_extra_text_column_is_ignored_and_known_extras_are_kept(tmp_path):
    p = tmp_path / "e.csv"
    write_episodes(p, [_episode()])
    _add_columns(p, ",note,pred_u", ",hello,1.5")
    (ep,) = read_episodes(p)
    assert list(ep.extra) == ["pn_direct", "pred_u"]
    assert ep.extra["pred_u"][2] == 1.5


def test_duplicate_known_column_is_an_error_naming_it(tmp_path):
    p = tmp_path / "e.csv"
    write_episodes(p, [_episode()])
    _add_columns(p, ",psi", ",0.1")
    with pytest.raises(EpisodeFormatError, match="`psi` appears more than once"):
        read_episodes(p)
    write_episodes(p, [_episode()])
    _add_columns(p, ",zz,zz", ",a,b")
    read_episodes(p)


def test_angle_far_outside_wrapped_range_is_refused_naming_row_and_column(tmp_path):
    p = tmp_path / "a.csv"
    ep = _episode()
    ep.x[3, 8] = 1e300
    write_episodes(p, [ep])
    with pytest.raises(EpisodeFormatError, match=r"a\.csv: row 4, column `psi`"):
        read_episodes(p)
    ep.x[3, 8] = math.pi
    write_episodes(p, [ep])
    read_episodes(p)


def test_planted_symlink_at_a_temporary_name_is_not_followed(tmp_path):
    victim = tmp_path / "victim"
    victim.write_text("keep")
    os.symlink(victim, tmp_path / "e.csv.tmp")
    write_episodes(tmp_path / "e.csv", [_episode()])
    assert victim.read_text() == "keep"
    assert sorted(x.name for x in tmp_path.iterdir()) == ["e.csv", "e.csv.tmp", "victim"]


def test_non_regular_episode_input_is_refused_up_front(tmp_path):
    fifo = tmp_path / "f.csv"
    os.mkfifo(fifo)
    with pytest.raises(EpisodeFormatError, match="not a regular file"):
        read_episodes(fifo)
