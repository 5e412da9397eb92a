"""Summaries of a dataset directory (``rmpdata info``): counts per table, sources, steps, types, validity."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import polars as pl

from rmpdata import kinematics
from rmpdata.dataset import Dataset, open_dataset, read_frame, schema


def dataset_info(path: Path | str) -> dict[str, Any]:
    """Figures that describe a dataset, computed part by part (page checksums verified).

    Returns a JSON-able dict: ``tables`` (rows per table), ``sources``, ``num_steps``/``current_step``
    values with their scenario counts, ``agent_types`` (tracks per object type), ``valid_fraction``
    (share of valid agent rows), ``history_valid_fraction`` (share of valid rows at steps <= current
    step), plus the manifest's stage, source, parent and derived-table notes, and ``kinematics``: how
    derived kinematic columns were made (``None`` when they all come from the source).
    """
    dataset = path if isinstance(path, Dataset) else open_dataset(path)
    manifest = dataset.manifest
    # Part by part through pyarrow (page checksums verified: a damaged part is an error, not a figure).
    scenario_frames: list[pl.DataFrame] = []
    counts = {"rows": 0, "valid_rows": 0, "history_rows": 0, "history_valid": 0}
    type_counts: dict[str, int] = {}
    for part in dataset.parts:
        scen = read_frame(
            dataset.part_file(part, "scenarios"), ["scenario_id", "source", "num_steps", "current_step", "dt"]
        )
        scenario_frames.append(scen)
        agents = read_frame(
            dataset.part_file(part, "agents"), ["scenario_id", "step", "valid", "object_type"]
        )
        figures = (
            agents.join(scen.select("scenario_id", "current_step"), on="scenario_id", how="left")
            .select(
                pl.len().alias("rows"),
                pl.col("valid").sum().alias("valid_rows"),
                (pl.col("step") <= pl.col("current_step")).sum().alias("history_rows"),
                (pl.col("valid") & (pl.col("step") <= pl.col("current_step"))).sum().alias("history_valid"),
            )
            .row(0, named=True)
        )
        for key in counts:
            counts[key] += int(figures[key] or 0)
        for object_type, tracks in (
            agents.filter(pl.col("step") == 0).group_by("object_type").agg(pl.len()).iter_rows()
        ):
            type_counts[object_type] = type_counts.get(object_type, 0) + int(tracks)
        del agents
    scenarios = (
        pl.concat(scenario_frames)
        if scenario_frames
        else pl.DataFrame(schema.empty_table("scenarios")).select(
            "scenario_id", "source", "num_steps", "current_step", "dt"
        )
    )
    types = pl.DataFrame(
        {"object_type": sorted(type_counts), "tracks": [type_counts[t] for t in sorted(type_counts)]},
        schema={"object_type": pl.String, "tracks": pl.UInt32},
    )
    validity = pl.DataFrame([counts])
    v = validity.row(0, named=True)
    return {
        "path": str(dataset.path),
        "source": manifest.get("source"),
        "stage": manifest.get("stage"),
        "is_split": dataset.is_split,
        "parent": manifest.get("parent"),
        "complete": manifest.get("complete", True),
        "parts": len(dataset.parts),
        "tables": dict(manifest.get("counts", {}).get("rows", {})),
        "scenarios": scenarios.height,
        "sources": dict(scenarios.group_by("source").len().sort("source").iter_rows()),
        "num_steps": dict(scenarios.group_by("num_steps").len().sort("num_steps").iter_rows()),
        "current_step": dict(scenarios.group_by("current_step").len().sort("current_step").iter_rows()),
        "agent_types": dict(types.iter_rows()),
        "valid_fraction": (v["valid_rows"] / v["rows"]) if v["rows"] else 0.0,
        "history_valid_fraction": (v["history_valid"] / v["history_rows"]) if v["history_rows"] else 0.0,
        "errors": len(manifest.get("errors", [])),
        "drops": len(manifest.get("drops", [])),
        "notes": manifest.get("config", {}).get("notes", []),
        "kinematics": kinematics.describe(manifest.get("config") or {}),
        "derived": sorted(manifest.get("derived", {})),
        "lineage": manifest.get("lineage"),
    }


def format_info(info: dict[str, Any]) -> str:
    """The human form of :func:`dataset_info`."""
    lines = [
        f"dataset    {info['path']}",
        f"source     {info['source']} (stage {info['stage']}{', split' if info['is_split'] else ''})",
        f"scenarios  {info['scenarios']:,} in {info['parts']} part(s)"
        + ("" if info["complete"] else "  [INCOMPLETE: a part failed, see manifest errors]"),
        "rows       " + ", ".join(f"{t} {n:,}" for t, n in sorted(info["tables"].items())),
        "steps      "
        + ", ".join(f"{k} steps x{v}" for k, v in info["num_steps"].items())
        + "; current step "
        + ", ".join(f"{k} x{v}" for k, v in info["current_step"].items()),
        "agents     " + ", ".join(f"{t} {n:,}" for t, n in info["agent_types"].items()),
        f"valid      {info['valid_fraction']:.1%} of agent rows, {info['history_valid_fraction']:.1%} of history rows",
    ]
    if info["parent"]:
        lines.append(
            f"parent     {info['parent']['path']} (manifest sha256 {info['parent']['manifest_sha256'][:12]})"
        )
    if info.get("lineage"):
        lineage = info["lineage"]
        parents = ", ".join(p["path"] for p in lineage.get("parents", []))
        lines.append(f"lineage    {lineage.get('operation')} of {parents}")
    if info["derived"]:
        lines.append("derived    " + ", ".join(info["derived"]))
    if info.get("kinematics"):
        lines.append(f"kinematics {info['kinematics']}")
    if info["errors"] or info["drops"]:
        lines.append(f"manifest   {info['errors']} error(s), {info['drops']} drop(s) recorded")
    for note in info["notes"]:
        lines.append(f"note       {note}")
    return "\n".join(lines)
