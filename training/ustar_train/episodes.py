"""The shared episode CSV (docs/data-format.md), Python side: read, write, group by split.

The Rust twin is the `ustar-episode` crate. Writing is atomic (temp file, then rename),
numbers are written with `repr` so they round-trip exactly.
"""

from __future__ import annotations

import csv
import math
import os
import stat
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import errors

DT = 0.02
STATE_NAMES = ["u", "v", "w", "p", "q", "r", "phi", "theta", "psi", "pn", "pe", "pd"]
CONTROL_NAMES = ["ctrl_elevator", "ctrl_aileron", "ctrl_rudder", "ctrl_throttle"]
WIND_NAMES = ["wind_n", "wind_e", "wind_d"]
OBS_NAMES = ["y_" + s for s in STATE_NAMES]
COLUMNS = (["episode_id", "t", "split"] + CONTROL_NAMES + WIND_NAMES + ["obs_mask"]
           + STATE_NAMES + OBS_NAMES)
# Further columns readers keep (docs/data-format.md): the generator's direct position and
# applied commands, the shadow recorder's predictions. Every other further column is
# ignored unread (a text value in it is no error).
KNOWN_EXTRA_COLUMNS = (["pn_direct", "pe_direct", "pd_direct",
                        "applied_elevator", "applied_aileron", "applied_rudder", "applied_throttle"]
                       + ["pred_" + s for s in STATE_NAMES] + ["pred_std_" + s for s in STATE_NAMES])
# How far outside (-pi, pi] (phi, psi) or [-pi/2, pi/2] (theta) an angle may lie, rad.
ANGLE_TOLERANCE = 1e-6
GROUPS = {
    "body_velocity": [0, 1, 2],
    "angular_rate": [3, 4, 5],
    "attitude": [6, 7, 8],
    "position": [9, 10, 11],
    "all": list(range(12)),
}


class EpisodeFormatError(ValueError):
    """An episode file or array does not follow docs/data-format.md."""


@dataclass
class Episode:
    """One uniformly sampled episode. Arrays are float64, one row per sample."""

    id: int
    split: str
    t: np.ndarray  # [N]
    u: np.ndarray  # [N, 4] controls
    w: np.ndarray  # [N, 3] wind NED
    obs_mask: np.ndarray  # [N] 0/1
    x: np.ndarray  # [N, 12] clean state
    y: np.ndarray  # [N, 12] stored noisy observation
    extra: dict[str, np.ndarray] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.t)

    def validate(self, where: str = "episode") -> None:
        n = len(self.t)
        shapes = {"u": (n, 4), "w": (n, 3), "obs_mask": (n,), "x": (n, 12), "y": (n, 12)}
        for name, shape in shapes.items():
            arr = getattr(self, name)
            if arr.shape != shape:
                raise EpisodeFormatError(f"{where} {self.id}: `{name}` has shape {arr.shape}, expected {shape}")
        for name, arr in self.extra.items():
            if arr.shape != (n,):
                raise EpisodeFormatError(f"{where} {self.id}: extra column `{name}` has shape {arr.shape}")
        for name in ("t", "u", "w", "x"):
            if not np.all(np.isfinite(getattr(self, name))):
                raise EpisodeFormatError(f"{where} {self.id}: `{name}` holds non-finite values")
        if "," in self.split or "\n" in self.split:
            raise EpisodeFormatError(f"{where} {self.id}: split label {self.split!r} has a comma or newline")


def _fmt(v: float) -> str:
    if v != v:
        return "nan"
    return repr(float(v))


def write_episodes(path: str | os.PathLike, episodes: list[Episode]) -> None:
    """Write episodes to one CSV atomically. All must share the same extra columns."""
    path = Path(path)
    extra_names = list(episodes[0].extra) if episodes else []
    for ep in episodes:
        ep.validate(str(path))
        if list(ep.extra) != extra_names:
            raise EpisodeFormatError(
                f"{path}: episode {ep.id} has extra columns {list(ep.extra)}, expected {extra_names}")
    # A fresh, exclusively created temporary (never a fixed name a symlink could sit at).
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent or ".")
    try:
        _write_rows(fd, episodes, extra_names)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def _write_rows(fd: int, episodes: list[Episode], extra_names: list[str]) -> None:
    with open(fd, "w", newline="\n", encoding="utf-8") as f:
        f.write(",".join(COLUMNS + extra_names) + "\n")
        for ep in episodes:
            cols = [ep.u, ep.w]
            for i in range(len(ep.t)):
                parts = [str(int(ep.id)), _fmt(ep.t[i]), ep.split]
                parts += [_fmt(v) for c in cols for v in c[i]]
                parts.append("1" if ep.obs_mask[i] else "0")
                parts += [_fmt(v) for v in ep.x[i]]
                parts += [_fmt(v) for v in ep.y[i]]
                parts += [_fmt(ep.extra[k][i]) for k in extra_names]
                f.write(",".join(parts) + "\n")
        f.flush()
        os.fsync(f.fileno())


def read_episodes(path: str | os.PathLike) -> list[Episode]:
    """Read every episode of one CSV file; raises EpisodeFormatError naming file, row and column."""
    path = Path(path)
    try:
        mode = os.stat(path).st_mode
    except OSError as e:
        raise EpisodeFormatError(f"{path}: {e.strerror}") from None
    if not stat.S_ISREG(mode):
        # A FIFO would block in open, a device never ends.
        raise EpisodeFormatError(f"{path}: not a regular file")
    with open(path, newline="", encoding="utf-8") as f:
        reader = csv.reader(f)
        try:
            header = next(reader)
        except StopIteration:
            raise EpisodeFormatError(f"{path}: empty file") from None
        missing = [c for c in COLUMNS if c not in header]
        if missing:
            raise EpisodeFormatError(f"{path}: missing required column(s) {missing}")
        known = set(COLUMNS) | set(KNOWN_EXTRA_COLUMNS)
        idx: dict[str, int] = {}
        for i, c in enumerate(header):
            if c not in known:
                continue  # unknown further column: ignored, never parsed
            if c in idx:
                raise EpisodeFormatError(f"{path}: column `{c}` appears more than once in the header")
            idx[c] = i
        extra_names = [c for c in header if c in idx and c not in COLUMNS]
        num_cols = [idx[c] for c in ["t"] + CONTROL_NAMES + WIND_NAMES + ["obs_mask"] + STATE_NAMES + OBS_NAMES]
        extra_cols = [idx[c] for c in extra_names]
        ids: list[int] = []
        splits: list[str] = []
        rows: list[list[float]] = []
        for rownum, rec in enumerate(reader, start=1):
            if len(rec) != len(header):
                raise EpisodeFormatError(f"{path}: row {rownum} has {len(rec)} fields, header has {len(header)}")
            try:
                ids.append(int(rec[idx["episode_id"]]))
            except ValueError:
                raise EpisodeFormatError(f"{path}: row {rownum}, column `episode_id`: "
                                         f"{rec[idx['episode_id']]!r} is not an integer") from None
            splits.append(rec[idx["split"]])
            vals = []
            for c in num_cols + extra_cols:
                try:
                    vals.append(float(rec[c]))
                except ValueError:
                    raise EpisodeFormatError(
                        f"{path}: row {rownum}, column `{header[c]}`: cannot parse {rec[c]!r}") from None
            rows.append(vals)
    if not rows:
        raise EpisodeFormatError(f"{path}: no data rows")
    data = np.asarray(rows, dtype=np.float64)
    ids_arr = np.asarray(ids)
    out: list[Episode] = []
    starts = np.flatnonzero(np.r_[True, ids_arr[1:] != ids_arr[:-1]])
    ends = np.r_[starts[1:], len(ids_arr)]
    seen: set[int] = set()
    for s, e in zip(starts, ends, strict=True):
        eid = int(ids_arr[s])
        if eid in seen:
            raise EpisodeFormatError(f"{path}: row {s + 1}: episode {eid} appears again after other episodes")
        seen.add(eid)
        d = data[s:e]
        ep = Episode(
            id=eid, split=splits[s], t=d[:, 0].copy(), u=d[:, 1:5].copy(), w=d[:, 5:8].copy(),
            obs_mask=d[:, 8].astype(np.int8), x=d[:, 9:21].copy(), y=d[:, 21:33].copy(),
            extra={n: d[:, 33 + k].copy() for k, n in enumerate(extra_names)},
        )
        ep.validate(str(path))
        _check_angles(path, s, ep)
        dt = np.diff(ep.t)
        if np.any(dt <= 0):
            row = s + 2 + int(np.argmax(dt <= 0))
            raise EpisodeFormatError(f"{path}: episode {eid}: time does not increase at row {row}")
        if np.any(np.abs(dt - DT) > 1e-5):
            k = int(np.argmax(np.abs(dt - DT) > 1e-5))
            raise EpisodeFormatError(
                f"{path}: episode {eid}: time gap at row {s + 2 + k} ({ep.t[k]} -> {ep.t[k + 1]} s)")
        out.append(ep)
    return out


def _check_angles(path: Path, first: int, ep: Episode) -> None:
    """Refuse an angle state outside its wrapped range by more than ANGLE_TOLERANCE."""
    for k, lim in ((6, math.pi), (7, math.pi / 2), (8, math.pi)):
        bad = np.flatnonzero((ep.x[:, k] < -lim - ANGLE_TOLERANCE) | (ep.x[:, k] > lim + ANGLE_TOLERANCE))
        if bad.size:
            i = int(bad[0])
            rng = "(-pi, pi]" if k != 7 else "[-pi/2, pi/2]"
            raise EpisodeFormatError(
                f"{path}: row {first + i + 1}, column `{STATE_NAMES[k]}`: angle {ep.x[i, k]} rad is outside "
                f"{rng} by more than {ANGLE_TOLERANCE} rad (angles must be wrapped)")


def read_dir(directory: str | os.PathLike) -> dict[str, list[Episode]]:
    """Read every `*.csv` in a folder and group the episodes by their `split` label."""
    directory = Path(directory)
    files = sorted(directory.glob("*.csv"))
    if not files:
        raise EpisodeFormatError(f"{directory}: no episode CSV files")
    groups: dict[str, list[Episode]] = {}
    for f in files:
        for ep in read_episodes(f):
            groups.setdefault(ep.split, []).append(ep)
    return groups


def read_split_file(data: str | os.PathLike, split: str, min_samples: int) -> list[Episode]:
    """The episodes of split `split` in `data/<split>.csv` (datagen's layout), each at least
    `min_samples` long, else UserError naming the file."""
    f = Path(data) / f"{split}.csv"
    if not f.is_file():
        raise errors.UserError(f"{f}: no such file (the {split} episodes, as datagen writes them)")
    eps = [e for e in read_episodes(f) if e.split == split]
    if not eps:
        raise errors.UserError(f"{f}: no episode of split {split}")
    short = [e.id for e in eps if len(e) < min_samples]
    if short:
        raise errors.UserError(f"{f}: flight {short[0]} has fewer than {min_samples} samples")
    return eps
