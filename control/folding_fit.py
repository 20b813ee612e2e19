"""Identifying the folding monitor's law from fold tests (``pliant params fit-folding DATA``).

A fold test pushes the arm to its fold at nodes of height and load direction, several times (several
plants, or repeated pushes of one real arm on a load cell); each push gives the fold force and the mode
(knee or ankle). The law (:class:`pliant.control.params.FoldingLaw`) holds, per node and mode, a
conservative fold force from the data's scatter::

    F_law = mean * (1 - k(n) * s_rel),   s_rel = max(the node's relative SD, the pooled one)

never above the lowest fold seen there. ``k(n)`` is the one-sided normal tolerance factor for ``n``
folds (Natrella's approximation): with 95 % confidence at most the quantile ``sigmas`` (2.33: one fold
in a hundred) of the plants folds below the law, however few the folds (k = 3.3 for 20, 2.9 for 40):
a scatter estimated from few plants is not trusted as if it were known. The pooled relative SD (every
node's folds about their mean; its ``n`` the largest node's, since one plant's creases are weak at
every node alike) stands in for a node with fewer than three folds of that mode. A mode not seen at a node (the other folded first)
is bounded below by the node's fold force: the law holds it at that bound. Directions are angles off
the arm's axis; pushes on either side of it are pooled (the law is indexed by the angle's size).

The data format (CSV, docs/folding.md): ``# source: ...`` and ``# date: YYYY-MM-DD`` comment lines, a
header with at least ``height_mm, direction_deg, fold_force_N, mode``, one row per push; a push that
did not fold has an empty force (it is left out).
"""

from __future__ import annotations

import csv
import datetime as _dt
import io
import math
import re
from dataclasses import dataclass

from pliant.control.errors import InvalidInputError
from pliant.control.params import FoldingLaw

REQUIRED_COLUMNS = ("height_mm", "direction_deg", "fold_force_N", "mode")
MODES = ("knee", "ankle")
MIN_PER_NODE = 3


@dataclass(frozen=True)
class FoldSample:
    """One fold: the arm's height (mm), the push's direction off its axis (deg), the force (N), the
    mode."""

    height_mm: float
    direction_deg: float
    force_N: float
    mode: str


@dataclass(frozen=True)
class FoldData:
    """Parsed fold-test data: the folds, the ``source`` and ``date`` its comments give."""

    samples: tuple[FoldSample, ...]
    source: str
    date: str
    skipped: int  # pushes without a fold


@dataclass(frozen=True)
class FitReport:
    """The law and how it was made: the pooled relative SD, the share of the data's folds below the
    law (what it would have missed), the folds per node."""

    law: FoldingLaw
    pooled_rel_sd: float
    below_law: int
    folds: int
    sigmas: float
    k_pooled: float


def parse_fold_csv(text: str, default_date: str | None = None, default_source: str = "") -> FoldData:
    """Parse fold-test CSV (module docstring). Bad rows raise :class:`InvalidInputError` naming the
    line."""
    source, date = default_source, default_date
    body = []
    for line in text.splitlines():
        s = line.strip()
        if s.startswith("#"):
            m = re.match(r"#\s*(source|date)\s*:\s*(.*)$", s)
            if m and m.group(1) == "source":
                source = m.group(2).strip()
            elif m:
                date = m.group(2).strip()
            body.append("")
            continue
        body.append(line)
    rows = list(csv.reader(io.StringIO("\n".join(body))))
    header_i = next((i for i, r in enumerate(rows) if any(c.strip() for c in r)), None)
    if header_i is None:
        raise InvalidInputError("fold-test data: no header (need " + ", ".join(REQUIRED_COLUMNS) + ")")
    header = [c.strip() for c in rows[header_i]]
    missing = [c for c in REQUIRED_COLUMNS if c not in header]
    if missing:
        raise InvalidInputError(f"fold-test data: missing column(s) {', '.join(missing)} in the header")
    col = {c: header.index(c) for c in REQUIRED_COLUMNS}
    samples, skipped = [], 0
    for i, r in enumerate(rows[header_i + 1 :], start=header_i + 2):
        if not any(c.strip() for c in r):
            continue
        if len(r) < len(header):
            raise InvalidInputError(f"fold-test data line {i}: {len(r)} fields, the header has {len(header)}")
        f_txt, mode = r[col["fold_force_N"]].strip(), r[col["mode"]].strip().lower()
        if not f_txt and not mode:
            skipped += 1  # a push that did not fold
            continue
        try:
            h, d, f = (float(r[col[c]]) for c in ("height_mm", "direction_deg", "fold_force_N"))
        except ValueError:
            raise InvalidInputError(
                f"fold-test data line {i}: height, direction and force must be numbers"
            ) from None
        if not all(math.isfinite(x) for x in (h, d, f)) or f <= 0.0 or h <= 0.0:
            raise InvalidInputError(f"fold-test data line {i}: height and force must be finite and positive")
        if abs(d) > 90.0:
            raise InvalidInputError(
                f"fold-test data line {i}: direction {d} deg is more than 90 deg off the axis"
            )
        if mode not in MODES:
            raise InvalidInputError(f"fold-test data line {i}: mode must be knee or ankle, got {mode!r}")
        samples.append(FoldSample(h, d, f, mode))
    if not samples:
        raise InvalidInputError("fold-test data: no folds")
    if date is None:
        raise InvalidInputError("fold-test data: no '# date: YYYY-MM-DD' line (and no date given)")
    try:
        _dt.date.fromisoformat(date)
    except ValueError:
        raise InvalidInputError(f"fold-test data: date {date!r} is not YYYY-MM-DD") from None
    return FoldData(tuple(samples), source, date, skipped)


#: Confidence of the tolerance bound (one-sided normal quantile of 95 %).
Z_CONFIDENCE = 1.645


def tolerance_factor(n: int, z_p: float, z_c: float = Z_CONFIDENCE) -> float:
    """One-sided normal tolerance factor: the mean minus ``k`` SDs of ``n`` samples is below the
    ``z_p`` quantile with confidence ``z_c`` (Natrella 1963; the exact factor for n = 20, 99 %, 95 %
    is 3.295, this gives 3.27)."""
    if n < 2:
        raise InvalidInputError("a tolerance bound needs at least two samples")
    a = 1.0 - z_c * z_c / (2.0 * (n - 1))
    b = z_p * z_p - z_c * z_c / n
    if a <= 0.0 or z_p * z_p - a * b < 0.0:
        return z_p + 3.0 * z_c  # too few samples for the approximation: a wide bound
    return (z_p + math.sqrt(z_p * z_p - a * b)) / a


def _key(x: float, step: float) -> float:
    return round(x / step) * step


def fit_folding_law(
    data: FoldData, sigmas: float = 2.33, unmeasured_factor: float = 0.8, source: str | None = None
) -> FitReport:
    """The conservative law of ``data`` (module docstring). Heights are grouped to 0.5 mm, direction
    sizes to 0.5 deg; every (height, direction) pair of the grid must have folds."""
    if not (math.isfinite(sigmas) and sigmas >= 0.0):
        raise InvalidInputError(f"sigmas must be >= 0, got {sigmas}")
    nodes: dict[tuple[float, float], list[FoldSample]] = {}
    for s in data.samples:
        nodes.setdefault((_key(s.height_mm, 0.5), _key(abs(s.direction_deg), 0.5)), []).append(s)
    hs = sorted({k[0] for k in nodes})
    ds = sorted({k[1] for k in nodes})
    holes = [(h, d) for h in hs for d in ds if (h, d) not in nodes]
    if holes:
        h, d = holes[0]
        raise InvalidInputError(
            f"fold-test data: no fold at {h:g} mm, {d:g} deg (the grid must be complete: every height at "
            f"every direction); {len(holes)} node(s) missing"
        )
    # Pooled relative scatter: every fold about its node-and-mode mean.
    resid: list[float] = []
    for ss in nodes.values():
        for m in MODES:
            f = [s.force_N for s in ss if s.mode == m]
            if len(f) >= 2:
                mu = sum(f) / len(f)
                resid += [x / mu - 1.0 for x in f]
    pooled = math.sqrt(sum(r * r for r in resid) / max(len(resid) - 1, 1)) if len(resid) >= 2 else 0.05
    n_pooled = max(2, max(max(sum(1 for s in ss if s.mode == m) for m in MODES) for ss in nodes.values()))
    k_pooled = tolerance_factor(n_pooled, sigmas)
    tables: dict[str, list[list[float]]] = {m: [[0.0] * len(ds) for _ in hs] for m in MODES}
    for i, h in enumerate(hs):
        for j, d in enumerate(ds):
            ss = nodes[(h, d)]
            fitted: dict[str, float] = {}
            for m in MODES:
                f = [s.force_N for s in ss if s.mode == m]
                if not f:
                    continue
                mu = sum(f) / len(f)
                margin = k_pooled * pooled
                if len(f) >= MIN_PER_NODE:
                    sd = math.sqrt(sum((x - mu) ** 2 for x in f) / (len(f) - 1))
                    margin = max(tolerance_factor(len(f), sigmas) * sd / mu, margin)
                fitted[m] = max(min(mu * (1.0 - margin), min(f)), 1e-3)
            low = min(fitted.values())
            for m in MODES:
                # Unseen here: it did not fold before the other mode did; bounded below by that fold.
                tables[m][i][j] = fitted.get(m, low)
    law = FoldingLaw(
        tuple(h / 1000.0 for h in hs),
        tuple(math.radians(d) for d in ds),
        tuple(tuple(r) for r in tables["knee"]),
        tuple(tuple(r) for r in tables["ankle"]),
        unmeasured_factor,
        source or data.source or "fold-test data",
        data.date,
    )
    below = 0
    for s in data.samples:
        i, j = hs.index(_key(s.height_mm, 0.5)), ds.index(_key(abs(s.direction_deg), 0.5))
        if s.force_N < min(tables["knee"][i][j], tables["ankle"][i][j]):
            below += 1
    return FitReport(law, pooled, below, len(data.samples), sigmas, k_pooled)


def law_toml(law: FoldingLaw, report: FitReport | None = None) -> str:
    """The ``[folding_law]`` section of a parameter file for ``law``."""

    def row(xs: tuple[float, ...]) -> str:
        return "[" + ", ".join(f"{x:.4g}" for x in xs) + "]"

    def esc(t: str) -> str:
        return t.replace("\\", "\\\\").replace('"', '\\"')

    lines = ["[folding_law]"]
    if report is not None:
        lines.append(
            f"# fitted by `pliant params fit-folding`: {report.folds} folds; fold force = mean x (1 - k x "
            f"relative SD), k the 95 %-confidence tolerance factor of the {report.sigmas:g}-sigma quantile "
            f"(pooled: k = {report.k_pooled:.2f}, relative SD {100 * report.pooled_rel_sd:.1f} %); "
            f"{report.below_law} of the folds fell below the law"
        )
    lines += [
        f'source = "{esc(law.source)}"',
        f'data_date = "{esc(law.data_date)}"',
        f"heights_mm = {row(tuple(1000.0 * h for h in law.heights_m))}",
        f"directions_deg = {row(tuple(math.degrees(d) for d in law.directions_rad))}",
        "# rows: heights; columns: directions off the arm's axis; conservative fold forces, N",
        "knee_force_N = [" + ", ".join(row(r) for r in law.knee_force_N) + "]",
        "ankle_force_N = [" + ", ".join(row(r) for r in law.ankle_force_N) + "]",
        f"unmeasured_factor = {law.unmeasured_factor:g}",
    ]
    return "\n".join(lines) + "\n"


def with_law(params_text: str, section: str) -> str:
    """A parameter file's text with its ``[folding_law]`` section (if any) replaced by ``section``."""
    out, skip = [], False
    for line in params_text.splitlines():
        s = line.strip()
        if s.startswith("[") and not s.startswith("[["):
            skip = s == "[folding_law]"
        if not skip:
            out.append(line)
    text = "\n".join(out).rstrip() + "\n"
    return text + "\n" + section
