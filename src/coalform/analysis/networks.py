"""The report's Networks section: results under message loss and robot crashes.

A database has *network dimensions* when some trial ran on an imperfect network (a channel,
failures or mobility other than ``none``, or more than one radio; docs/network.md). Each trial
is then placed by its **loss rate** (the ``loss=P`` of its channel, 0 without one), its **crash
fraction** (the ``crash=F`` of its failures, 0 without) and its *panel*: composition, topology
and whatever else of the network differs from the defaults (the channel's delay, burst and
rate, the failures' window and rejoin, mobility, radio; the collective size and percent tasks
when they vary), so trials that differ in anything but
loss and crash never share a point.

Per algorithm and network cell (combination x topology x conditions) :func:`network_cells`
summarises the successful trials, as the paper's tables do: median ``percent_utility_survivors``
(the utility as a percentage of the optimum over the robots alive at the end), communication,
``runtime_s``, ``critical_path_s`` and ``network_time_s`` (the radio model's time).
:func:`network_viability` judges each such cell by the viability criteria, percent utility taken
against the survivors' optimum, and :func:`viability_by_level` says per loss and crash level
which algorithms still meet all four in every panel where they ran.

Transport (``transport = raw | reliable``, :mod:`coalform.algorithms.transport`): a grid's
reliable variants are algorithms of their own (``<label>+reliable``), so every table and figure
counts them; :func:`transport_comparison` pairs each with its raw entry (same registry name,
same parameters but ``transport``) and says per loss and crash level how much of the raw
protocol's loss-induced utility drop the reliable transport wins back.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import pandas as pd

from coalform.analysis.viability import CRITERIA, Thresholds, Verdict, cell_verdicts
from coalform.scenario import NETWORK_COLUMNS as _SCENARIO_NETWORK_COLUMNS
from coalform.scenario import NetworkSpecs

__all__ = [
    "NETWORK_COLUMNS",
    "NETWORK_METRICS",
    "has_networks",
    "network_cells",
    "network_frame",
    "network_viability",
    "transport_comparison",
    "transport_display",
    "viability_by_level",
]

NETWORK_COLUMNS: tuple[str, ...] = _SCENARIO_NETWORK_COLUMNS
"""The network dimensions of a trial (canonical spec strings;
:data:`coalform.scenario.NETWORK_COLUMNS`)."""

_DEFAULTS = NetworkSpecs().to_columns()

NETWORK_METRICS: dict[str, str] = {
    "percent_utility_survivors": "percent utility of the survivors' optimum (%)",
    "communication_mb": "communication (MB)",
    "network_time_s": "network time (s)",
}
"""The metrics drawn against loss and crash rate, with their axis labels."""

CELL_KEYS: tuple[str, ...] = (
    "algorithm",
    "service_types",
    "services_per_robot",
    "robots",
    "percent_tasks",
    "topology",
    "panel",
    "loss",
    "crash",
)
"""Keys of a network cell (``panel`` names composition, topology and the other conditions)."""

_SUMMARIES: tuple[str, ...] = (
    "percent_utility_survivors",
    "communication_mb",
    "runtime_s",
    "critical_path_s",
    "network_time_s",
    "messages_lost",
    "robots_failed",
)


def _column(frame: pd.DataFrame, name: str) -> pd.Series:
    if name in frame.columns:
        return frame[name].fillna(_DEFAULTS[name]).astype(str)
    return pd.Series(_DEFAULTS[name], index=frame.index)


def has_networks(frame: pd.DataFrame) -> bool:
    """Whether any trial ran on an imperfect network (or the radio varies).

    Examples
    --------
    >>> has_networks(pd.DataFrame({"channel": ["none", "none"]}))
    False
    >>> has_networks(pd.DataFrame({"channel": ["none", "loss=0.1"]}))
    True
    """
    for name in ("channel", "failures", "mobility"):
        if (_column(frame, name) != "none").any():
            return True
    return bool(_column(frame, "radio").nunique() > 1)


def _split(spec: str, key: str) -> tuple[float, str]:
    """The value of ``key=V`` in a canonical spec and the rest of the spec (``""`` if none).

    Examples
    --------
    >>> _split("loss=0.1,delay=1-3", "loss"), _split("none", "loss"), _split("crash=0.05", "crash")
    ((0.1, 'delay=1-3'), (0.0, ''), (0.05, ''))
    """
    if spec.strip().lower() == "none":
        return 0.0, ""
    value, rest = 0.0, []
    for part in (p.strip() for p in spec.split(",")):
        name, _, v = part.partition("=")
        if name.strip() == key:
            value = float(v)
        elif part:
            rest.append(part)
    return value, ",".join(rest)


def network_frame(frame: pd.DataFrame) -> pd.DataFrame:
    """A prepared frame with the network columns: ``loss``, ``crash``, ``panel`` and defaults.

    ``frame`` must have been through :func:`coalform.analysis.stats.prepare`. Trials without
    ``percent_utility_survivors`` (older databases, or no failure) take their
    ``percent_utility``, which is the same thing when no robot failed.

    Examples
    --------
    >>> df = pd.DataFrame({"composition": "S=1, k=1", "topology": "complete",
    ...     "channel": ["none", "loss=0.1,delay=1-3"], "failures": ["crash=0.05", "none"],
    ...     "percent_utility": 90.0})
    >>> nf = network_frame(df)
    >>> nf[["loss", "crash", "panel"]].values.tolist()
    [[0.0, 0.05, 'S=1, k=1 · complete'], [0.1, 0.0, 'S=1, k=1 · complete · delay=1-3']]
    """
    df = frame.copy()
    for name in NETWORK_COLUMNS:
        df[name] = _column(df, name)
    if "topology" not in df.columns:
        df["topology"] = "complete"
    df["topology"] = df["topology"].fillna("complete").astype(str)
    loss = [_split(c, "loss") for c in df["channel"]]
    crash = [_split(f, "crash") for f in df["failures"]]
    df["loss"] = [v for v, _ in loss]
    df["crash"] = [v for v, _ in crash]
    radio_varies = df["radio"].nunique() > 1
    sizes = df["robots"] if "robots" in df.columns else pd.Series("", index=df.index)
    pcts = df["percent_tasks"] if "percent_tasks" in df.columns else pd.Series("", index=df.index)
    show_n, show_p = sizes.nunique() > 1, pcts.nunique() > 1
    panels = []
    for (_, c_rest), (_, f_rest), mob, radio, comp, topo, n, p in zip(
        loss,
        crash,
        df["mobility"],
        df["radio"],
        df["composition"],
        df["topology"],
        sizes,
        pcts,
        strict=True,
    ):
        parts = [f"n={n}" if show_n else "", f"{p:g} % tasks" if show_p else ""]
        parts += [str(comp), str(topo), c_rest, f_rest]
        parts.append("" if mob == "none" else f"mobility {mob}")
        parts.append(f"radio {radio}" if radio_varies else "")
        panels.append(" · ".join(p for p in parts if p))
    df["panel"] = panels
    pus = pd.to_numeric(
        df.get("percent_utility_survivors", pd.Series(np.nan, index=df.index)), errors="coerce"
    )
    df["percent_utility_survivors"] = pus.fillna(df["percent_utility"]).astype(float)
    for name in ("critical_path_s", "network_time_s", "messages_lost", "robots_failed"):
        values = df.get(name, pd.Series(np.nan, index=df.index))
        df[name] = pd.to_numeric(values, errors="coerce").astype(float)
    return df


def network_cells(nframe: pd.DataFrame) -> pd.DataFrame:
    """One row per algorithm and network cell: counts, success rate and summaries.

    Columns: :data:`CELL_KEYS`, ``channel``, ``failures``, ``mobility``, ``radio``, ``trials``
    (applicable), ``successes``, ``success_rate`` (%), and ``<m>_median`` / ``_min`` / ``_max``
    over the successful trials for ``percent_utility_survivors``, ``communication_mb``,
    ``runtime_s``, ``critical_path_s``, ``network_time_s``, ``messages_lost`` and
    ``robots_failed``.

    Examples
    --------
    >>> from coalform.analysis.stats import prepare
    >>> df = prepare(pd.DataFrame({"algorithm": "a", "robots": 10, "percent_tasks": 10,
    ...     "service_types": 1, "services_per_robot": 1, "status": "ok",
    ...     "success": [True, False], "percent_utility": [100.0, 0.0], "runtime_s": 1.0,
    ...     "communication_bytes": 0, "channel": "loss=0.1", "network_time_s": [2.0, 3.0]}))
    >>> row = network_cells(network_frame(df)).iloc[0]
    >>> float(row.loss), int(row.trials), float(row.success_rate), float(row.network_time_s_max)
    (0.1, 2, 50.0, 2.0)
    """
    keys = [*CELL_KEYS, *NETWORK_COLUMNS]
    rows: list[dict[str, Any]] = []
    for key, grp in nframe.groupby(keys, sort=True):
        applicable = grp[grp["status"] != "not_applicable"]
        if applicable.empty:
            continue
        ok = applicable[applicable["success"]]
        row: dict[str, Any] = {
            k: (v.item() if isinstance(v, np.generic) else v)
            for k, v in zip(keys, key, strict=True)
        }
        row["trials"] = len(applicable)
        row["successes"] = len(ok)
        row["success_rate"] = 100.0 * len(ok) / len(applicable)
        for m in _SUMMARIES:
            values = ok[m].dropna()
            for stat in ("median", "min", "max"):
                row[f"{m}_{stat}"] = (
                    float(getattr(values, stat)()) if not values.empty else float("nan")
                )
        rows.append(row)
    return pd.DataFrame(rows)


def network_viability(nframe: pd.DataFrame, thresholds: Thresholds | None = None) -> pd.DataFrame:
    """The viability criteria per algorithm and network cell, utility against the survivors.

    One row per algorithm x network cell x criterion (``success``, ``runtime``,
    ``communication``, ``utility``, ``all``): the cell keys, ``criterion``, ``verdict`` and
    ``value`` (success rate, slowest runtime, largest communication in MB, lowest percent
    utility of the survivors' optimum over the successful trials), ``trials``.

    Examples
    --------
    >>> from coalform.analysis.stats import prepare
    >>> df = prepare(pd.DataFrame({"algorithm": "a", "robots": 10, "percent_tasks": 10,
    ...     "service_types": 1, "services_per_robot": 1, "status": "ok", "success": [True],
    ...     "percent_utility": 80.0, "percent_utility_survivors": 99.0, "runtime_s": 1.0,
    ...     "communication_bytes": 0, "failures": "crash=0.1"}))
    >>> v = network_viability(network_frame(df))
    >>> dict(zip(v.criterion, v.verdict))["utility"], float(v.crash.iloc[0])
    ('met', 0.1)
    """
    th = thresholds or Thresholds()
    keys = list(CELL_KEYS)
    rows: list[dict[str, Any]] = []
    applicable = nframe[nframe["status"] != "not_applicable"]
    for key, grp in applicable.groupby(keys, sort=True):
        base = {
            k: (v.item() if isinstance(v, np.generic) else v)
            for k, v in zip(keys, key, strict=True)
        }
        for crit, (verdict, value) in cell_verdicts(
            grp, th, utility="percent_utility_survivors"
        ).items():
            rows.append(
                {
                    **base,
                    "criterion": crit,
                    "verdict": verdict.value,
                    "value": value,
                    "trials": len(grp),
                }
            )
    return pd.DataFrame(rows, columns=[*keys, "criterion", "verdict", "value", "trials"])


_SHORT = {
    "success": "success",
    "runtime": "runtime",
    "communication": "comm.",
    "utility": "utility",
}


def level_label(loss: float, crash: float) -> tuple[str, str]:
    """Display forms of a loss rate and a crash fraction (percent).

    Examples
    --------
    >>> level_label(0.01, 0.0)
    ('1 %', '0 %')
    """
    return f"{100 * loss:g} %", f"{100 * crash:g} %"


def viability_by_level(
    nviab: pd.DataFrame, algorithms: Sequence[str] | None = None
) -> pd.DataFrame:
    """Per loss and crash level, which algorithms still meet all four viability criteria.

    One row per (extra panel conditions,) loss and crash level, one column per algorithm: ``met
    k/n`` where ``k`` of the ``n`` panels (composition x topology) the algorithm ran in meet all
    four criteria, followed by the criteria that are not met in some panel (a metric criterion
    only where the panel had a successful trial to measure); ``n/a`` where the
    algorithm did not run. The hidden ``_<algorithm>`` columns hold ``k / n`` (for colouring
    and sorting).

    Examples
    --------
    >>> v = pd.DataFrame({"algorithm": "a", "panel": ["P1", "P2"] * 5, "loss": 0.1,
    ...     "crash": 0.0, "criterion": ["success"] * 2 + ["runtime"] * 2
    ...     + ["communication"] * 2 + ["utility"] * 2 + ["all"] * 2,
    ...     "verdict": ["met", "met", "met", "met", "met", "met", "met", "not met", "met",
    ...     "not met"]})
    >>> viability_by_level(v).to_dict("records")
    [{'loss': '10 %', 'crash': '0 %', 'a': 'met 1/2 (not: utility)', '_a': 0.5}]
    """
    if nviab.empty:
        return pd.DataFrame(columns=["loss", "crash"])
    algs = sorted(nviab["algorithm"].unique()) if algorithms is None else list(algorithms)
    rows: list[dict[str, Any]] = []
    for (loss, crash), grp in nviab.groupby(["loss", "crash"], sort=True):
        loss_text, crash_text = level_label(float(loss), float(crash))
        row: dict[str, Any] = {"loss": loss_text, "crash": crash_text}
        for alg in algs:
            mine = grp[grp["algorithm"] == alg]
            whole = mine[mine["criterion"] == "all"]
            if whole.empty:
                row[alg], row[f"_{alg}"] = "n/a", float("nan")
                continue
            n = len(whole)
            k = int((whole["verdict"] == Verdict.MET.value).sum())
            failing = []
            for c in ("success", "runtime", "communication", "utility"):
                crit = mine[mine["criterion"] == c]
                if c != "success" and "value" in crit.columns:
                    # a panel without a successful trial fails success; its unmeasured
                    # metrics are not named as well
                    crit = crit[crit["value"].notna()]
                if (crit["verdict"] != Verdict.MET.value).any():
                    failing.append(_SHORT[c])
            text = f"met {k}/{n}"
            if failing:
                text += f" (not: {', '.join(failing)})"
            row[alg], row[f"_{alg}"] = text, k / n
        rows.append(row)
    return pd.DataFrame(rows)


def viability_detail(nviab: pd.DataFrame) -> pd.DataFrame:
    """The per-panel verdicts, one row per algorithm, panel, loss and crash level.

    Columns: ``algorithm``, ``panel``, ``loss``, ``crash`` (display), then per criterion its
    verdict and deciding value (``"met (100 %)"``).

    Examples
    --------
    >>> v = pd.DataFrame({"algorithm": "a", "panel": "P", "loss": 0.0, "crash": 0.05,
    ...     "criterion": ["success", "all"], "verdict": ["met", "met"],
    ...     "value": [100.0, float("nan")]})
    >>> viability_detail(v).to_dict("records")
    [{'algorithm': 'a', 'panel': 'P', 'loss': '0 %', 'crash': '5 %', 'success rate': \
'met (100 %)', 'all four': 'met'}]
    """
    units = {"success": " %", "runtime": " s", "communication": " MB", "utility": " %"}
    rows: list[dict[str, Any]] = []
    for (alg, panel, loss, crash), grp in nviab.groupby(
        ["algorithm", "panel", "loss", "crash"], sort=True
    ):
        loss_text, crash_text = level_label(float(loss), float(crash))
        row: dict[str, Any] = {
            "algorithm": alg,
            "panel": panel,
            "loss": loss_text,
            "crash": crash_text,
        }
        by = {r["criterion"]: r for r in grp.to_dict("records")}
        for crit, label in CRITERIA.items():
            if crit not in by:
                continue
            r = by[crit]
            value = r.get("value", float("nan"))
            if crit == "all" or value is None or np.isnan(float(value)):
                row[_detail_label(label)] = str(r["verdict"])
            else:
                row[_detail_label(label)] = f"{r['verdict']} ({float(value):.3g}{units[crit]})"
        rows.append(row)
    return pd.DataFrame(rows)


def _detail_label(label: str) -> str:
    return "percent utility (survivors)" if label == "percent utility" else label


def _transport_of(params: Any) -> tuple[str, str]:
    """``(transport, the other parameters as canonical JSON)`` of a trial's ``params`` (JSON
    text or a mapping); ``raw`` when it sets none.

    Examples
    --------
    >>> _transport_of('{"eps_inc": 1, "transport": "reliable"}'), _transport_of(None)
    (('reliable', '{"eps_inc": 1}'), ('raw', '{}'))
    """
    import json

    if isinstance(params, str):
        try:
            params = json.loads(params)
        except ValueError:
            params = {}
    values = dict(params) if isinstance(params, dict) else {}
    transport = values.pop("transport", "raw")
    return str(transport), json.dumps(values, sort_keys=True)


def transport_comparison(nframe: pd.DataFrame) -> pd.DataFrame:
    """Raw against reliable transport, per paired algorithm and loss and crash level.

    A reliable trial (``transport = "reliable"`` in its parameters) is paired with the raw
    trials of the same registry name and the same other parameters; pairs are named by the raw
    entry's label. Per pair and level: ``trials_raw`` / ``trials_reliable`` (applicable),
    ``success_raw`` / ``success_reliable`` (%), and ``utility_raw`` / ``utility_reliable``, the
    **mean** percent of the survivors' optimum over the applicable trials, an unsuccessful
    trial counting 0 (a timeout gives nothing); ``drop`` is the raw protocol's loss-induced
    drop, ``utility_raw`` at loss 0 and the same crash level minus ``utility_raw``, and
    ``explained`` the share of it the reliable transport wins back, ``(utility_reliable -
    utility_raw) / drop`` (NaN at loss 0 or where the drop is under 0.5 points). Empty when the
    frame has no reliable trial (or no ``registry_name`` and ``params`` columns).

    Examples
    --------
    >>> df = pd.DataFrame({"algorithm": ["a", "a", "a+reliable", "a+reliable"],
    ...     "registry_name": "a", "params": ["{}"] * 2 + ['{"transport": "reliable"}'] * 2,
    ...     "loss": [0.0, 0.1, 0.0, 0.1], "crash": 0.0,
    ...     "status": "ok", "success": True, "percent_utility_survivors": [100.0, 40, 100, 85]})
    >>> row = transport_comparison(df).iloc[1]
    >>> row.algorithm, float(row.utility_raw), float(row.utility_reliable), float(row.explained)
    ('a', 40.0, 85.0, 0.75)
    """
    columns = [
        "algorithm",
        "reliable_label",
        "loss",
        "crash",
        "trials_raw",
        "trials_reliable",
        "success_raw",
        "success_reliable",
        "utility_raw",
        "utility_reliable",
        "drop",
        "explained",
    ]
    if not {"registry_name", "params"} <= set(nframe.columns) or nframe.empty:
        return pd.DataFrame(columns=columns)
    df = nframe[nframe["status"] != "not_applicable"].copy()
    parsed = [_transport_of(p) for p in df["params"]]
    df["_transport"] = [t for t, _ in parsed]
    df["_pair"] = [f"{r}\n{rest}" for r, (_, rest) in zip(df["registry_name"], parsed, strict=True)]
    pus = pd.to_numeric(df["percent_utility_survivors"], errors="coerce").fillna(0.0)
    df["_value"] = np.where(df["success"].astype(bool), pus, 0.0)
    rows: list[dict[str, Any]] = []
    for _, grp in df.groupby("_pair", sort=True):
        raw, rel = grp[grp["_transport"] == "raw"], grp[grp["_transport"] == "reliable"]
        if raw.empty or rel.empty:
            continue
        raw_label, rel_label = str(raw["algorithm"].iloc[0]), str(rel["algorithm"].iloc[0])
        base = raw[raw["loss"] == 0.0].groupby("crash")["_value"].mean()
        levels = sorted(set(zip(grp["loss"], grp["crash"], strict=True)))
        for loss, crash in levels:
            a = raw[(raw["loss"] == loss) & (raw["crash"] == crash)]
            b = rel[(rel["loss"] == loss) & (rel["crash"] == crash)]
            if a.empty or b.empty:
                continue
            u_a, u_b = float(a["_value"].mean()), float(b["_value"].mean())
            drop = float(base.get(crash, np.nan)) - u_a if loss > 0 else float("nan")
            share = (u_b - u_a) / drop if loss > 0 and drop >= 0.5 else float("nan")
            rows.append(
                {
                    "algorithm": raw_label,
                    "reliable_label": rel_label,
                    "loss": float(loss),
                    "crash": float(crash),
                    "trials_raw": len(a),
                    "trials_reliable": len(b),
                    "success_raw": 100.0 * float(a["success"].astype(bool).mean()),
                    "success_reliable": 100.0 * float(b["success"].astype(bool).mean()),
                    "utility_raw": u_a,
                    "utility_reliable": u_b,
                    "drop": drop,
                    "explained": share,
                }
            )
    return pd.DataFrame(rows, columns=columns)


def transport_display(comparison: pd.DataFrame) -> pd.DataFrame:
    """:func:`transport_comparison` for people: one row per loss and crash level, one column
    per algorithm, ``raw -> reliable`` mean percent of the survivors' optimum and, under loss,
    the share of the raw drop won back.

    Examples
    --------
    >>> c = pd.DataFrame({"algorithm": "a", "loss": [0.0, 0.1], "crash": 0.0,
    ...     "utility_raw": [100.0, 40.0], "utility_reliable": [100.0, 85.0],
    ...     "explained": [float("nan"), 0.75]})
    >>> transport_display(c).to_dict("records")[1]
    {'loss': '10 %', 'crash': '0 %', 'a': '40.0 → 85.0 % (75 % of the drop)'}
    """
    if comparison.empty:
        return pd.DataFrame(columns=["loss", "crash"])
    algs = list(dict.fromkeys(comparison["algorithm"]))
    rows: list[dict[str, Any]] = []
    for (loss, crash), grp in comparison.groupby(["loss", "crash"], sort=True):
        loss_text, crash_text = level_label(float(loss), float(crash))
        row: dict[str, Any] = {"loss": loss_text, "crash": crash_text}
        for alg in algs:
            mine = grp[grp["algorithm"] == alg]
            if mine.empty:
                row[alg] = "n/a"
                continue
            r = mine.iloc[0]
            text = f"{r['utility_raw']:.1f} → {r['utility_reliable']:.1f} %"
            if not np.isnan(float(r["explained"])):
                text += f" ({100 * float(r['explained']):.0f} % of the drop)"
            row[alg] = text
        rows.append(row)
    return pd.DataFrame(rows)
