"""Share a split without sharing data: export its mask file, and rebuild the split from a dataset copy.

WOMD's and Argoverse's licences forbid republishing the data, so a split travels as a *mask file*: one
Parquet file with a row for every track the split changed (its columns and metadata are
:mod:`rmpdata.masking.mask_format`). :func:`export_mask` writes it from a split and its parent;
:func:`apply_mask` checks a recipient's copy of the parent against it and rebuilds the split bit for bit.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
from tqdm.auto import tqdm

from rmpdata.arrays import BoolArray, FloatArray, IntArray
from rmpdata.dataset import Dataset, open_dataset, sha256_file, write_parquet_atomic
from rmpdata.engine.choice import EngineLike
from rmpdata.engine.progress import show_progress
from rmpdata.engine.stage import PartOutput, PartTask
from rmpdata.errors import InputError, RmpdataError
from rmpdata.kinematics import Rederive
from rmpdata.masking.batch import (
    FRAGMENT_SEPARATOR,
    NOISE_COLUMNS,
    NOISE_QUANTUM,
    ScenarioRun,
    TrackBatch,
    scenario_runs,
)
from rmpdata.masking.config import Pipeline
from rmpdata.masking.figures import add_figures, summarise
from rmpdata.masking.mask_format import (
    MASK_FORMAT,
    MASK_SCHEMA,
    MASK_VERSION,
    METADATA_KEY,
    PINNED_TABLES,
    all_part_digests,
    binary_rows,
    check_mask_size,
    content_digest,
    read_mask_metadata,
    unpack_rows,
)
from rmpdata.masking.split import (
    MASK_STAGE,
    MaskSummary,
    build_split_part,
    check_output_path,
    copied_files,
    made_from,
    parent_file_hashes,
    parent_part_tasks,
    run_split_stage,
)
from rmpdata.storage import AnyPath, as_path


@dataclass(frozen=True)
class ExportSummary:
    """What ``export_mask`` wrote: the file, its size, the tracks it records, the split it describes."""

    path: Path
    bytes: int
    tracks: int
    split: AnyPath


def _first_row_values(table: pa.Table, column: str, num_tracks: int, num_steps: int) -> pa.Array:
    return (
        table.column(column)
        .take(pa.array(np.arange(num_tracks, dtype=np.int64) * num_steps))
        .combine_chunks()
    )


def _float_grid(table: pa.Table, column: str, num_tracks: int, num_steps: int, history: int) -> FloatArray:
    """(num_tracks, history) float64 history of ``column`` in its units (nulls NaN)."""
    values = table.column(column).combine_chunks().to_numpy(zero_copy_only=False).astype(np.float64)
    return values.reshape(num_tracks, num_steps)[:, :history]


def _bool_grid(table: pa.Table, column: str, num_tracks: int, num_steps: int, history: int) -> BoolArray:
    """(num_tracks, history) bool history of ``column`` (nulls False)."""
    values = table.column(column).combine_chunks().fill_null(False).to_numpy(zero_copy_only=False)
    return values.reshape(num_tracks, num_steps)[:, :history]


def _noise_quanta(observed: FloatArray, base: FloatArray, column: str) -> IntArray:
    """(N, H) int64 noise in ``NOISE_QUANTUM[column]`` units from (N, H) float64 observed and base values.

    Zero where either is missing.
    """
    delta = observed - base
    if column == "heading":
        delta = np.mod(delta + np.pi, 2.0 * np.pi) - np.pi
    quanta = np.rint(delta / NOISE_QUANTUM[column])
    return np.where(np.isfinite(quanta), quanta, 0).astype(np.int64)


def _check_noise_recorded(
    part: str,
    column: str,
    quanta: IntArray,
    observed: FloatArray,
    base: FloatArray,
    split_valid: BoolArray,
    split_rows: pa.Table,
    scenario_ids: pa.Array,
    track_ids: pa.Array,
) -> None:
    """``RmpdataError`` unless ``base + quanta`` rebuilds the split's ``column`` exactly where observed.

    ``quanta`` is (N, H) int64 in ``NOISE_QUANTUM[column]`` units; ``observed`` and ``base`` are (N, H)
    float64 in the column's units ([m], [rad], [m/s]); ``split_valid`` is (N, H) bool.

    ``apply`` adds the recorded quanta to the recipient's values the way the mask stage did; if the
    recovered integers do not give the split's values back (noise too large for the column's float
    precision, or not a whole number of quanta), the mask file could not rebuild the split, so export
    refuses instead of writing it.
    """
    dtype = np.dtype(split_rows.schema.field(column).type.to_pandas_dtype())
    rebuilt = base + quanta * NOISE_QUANTUM[column]
    if column == "heading":  # the mask stage wraps the headings it adds noise to, and only those
        rebuilt = np.where(quanta != 0, np.mod(rebuilt + np.pi, 2.0 * np.pi) - np.pi, base)
    rebuilt, observed = rebuilt.astype(dtype), observed.astype(dtype)
    # A state the source lacks is null on a valid row (e.g. a derived velocity): null stays null.
    with np.errstate(invalid="ignore"):
        wrong = split_valid & (rebuilt != observed) & ~(np.isnan(rebuilt) & np.isnan(observed))
    if wrong.any():
        track, step = (int(v) for v in np.argwhere(wrong)[0])
        raise RmpdataError(
            f"part {part}, scenario {scenario_ids[track].as_py()}, track {track_ids[track].as_py()}, step "
            f"{step}: the {column} noise ({observed[track, step] - base[track, step]:.6g}) is not a whole "
            f"number of {NOISE_QUANTUM[column]:g} quanta within the column's float precision, so a mask "
            f"file could not rebuild the split exactly ({int(wrong.sum())} value(s)); refusing to export"
        )


def _noise_lists(quanta: IntArray, observed: BoolArray) -> pa.Array:
    """One list per row: ``quanta`` (M, H) int64 at the row's ``observed`` (M, H) steps; null if no noise."""
    has = np.any((quanta != 0) & observed, axis=1)
    counts = np.where(has, observed.sum(axis=1), 0)
    offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int32)
    values = quanta[observed & has[:, None]].astype(np.int64)
    return pa.ListArray.from_arrays(pa.array(offsets), pa.array(values, type=pa.int64()), mask=pa.array(~has))


def _run_rows(
    part: str,
    run_split: ScenarioRun,
    split_rows: pa.Table,
    run_parent: ScenarioRun,
    parent_rows: pa.Table,
    rederived: tuple[str, ...] = (),
) -> pa.Table | None:
    """Mask rows of one run of scenarios: the changed tracks and every fragment.

    ``rederived`` columns carry no noise (apply derives them again from the observed positions).
    """
    t, h = run_parent.num_steps, run_parent.current_step + 1
    n_parent = parent_rows.num_rows // t
    n_split = split_rows.num_rows // t
    ids = pa.array(run_parent.scenario_ids, pa.string())
    parent_scen = pc.index_in(_first_row_values(parent_rows, "scenario_id", n_parent, t), value_set=ids)
    parent_scen = parent_scen.to_numpy(zero_copy_only=False).astype(np.int64)
    split_scen_ids = _first_row_values(split_rows, "scenario_id", n_split, t)
    split_scen = pc.index_in(split_scen_ids, value_set=ids).to_numpy(zero_copy_only=False).astype(np.int64)
    per_scenario = np.bincount(parent_scen, minlength=len(ids))
    first_track = np.concatenate([[0], np.cumsum(per_scenario)])
    split_index = _first_row_values(split_rows, "track_index", n_split, t).to_numpy(zero_copy_only=False)
    split_ids = _first_row_values(split_rows, "track_id", n_split, t)
    parent_ids = _first_row_values(parent_rows, "track_id", n_parent, t)
    original = split_index < per_scenario[split_scen]
    source = np.full(n_split, -1, dtype=np.int64)
    source[original] = first_track[split_scen[original]] + split_index[original]
    if not pc.all(
        pc.equal(split_ids.filter(pa.array(original)), parent_ids.take(pa.array(source[original])))
    ).as_py():
        raise RmpdataError(f"part {part}: the split's tracks do not match its parent's; is this its parent?")
    switch = np.full(n_split, -1, dtype=np.int64)
    fragments = np.flatnonzero(~original)
    if fragments.size:
        parsed = pc.extract_regex(
            split_ids.take(pa.array(fragments)), rf"^(?P<src>.*){FRAGMENT_SEPARATOR}(?P<s>[0-9]+)$"
        )
        if parsed.null_count:
            raise RmpdataError(
                f"part {part}: an extra track's id is not a fragment id (<id>{FRAGMENT_SEPARATOR}<step>)"
            )
        src_ids = parsed.field("src")
        switch[fragments] = pc.cast(parsed.field("s"), pa.int64()).to_numpy(zero_copy_only=False)
        parent_keys = pl.DataFrame(
            {"scen": parent_scen, "id": pl.from_arrow(parent_ids), "pos": np.arange(n_parent)}
        )
        wanted = pl.DataFrame({"scen": split_scen[fragments], "id": pl.from_arrow(src_ids)})
        matched = wanted.join(parent_keys, on=["scen", "id"], how="left", maintain_order="left")["pos"]
        if matched.null_count():
            raise RmpdataError(f"part {part}: a fragment's source track is not in the parent")
        source[fragments] = matched.to_numpy()
    split_valid = _bool_grid(split_rows, "valid", n_split, t, h)
    base_valid = _bool_grid(parent_rows, "valid", n_parent, t, h)[source]
    changed = ~original | np.any(split_valid != base_valid, axis=1)
    quanta: dict[str, IntArray] = {}
    for column in NOISE_COLUMNS:
        if column in rederived:
            quanta[column] = np.zeros((n_split, h), dtype=np.int64)
            continue
        observed_values = _float_grid(split_rows, column, n_split, t, h)
        base_values = _float_grid(parent_rows, column, n_parent, t, h)[source]
        q = np.where(split_valid, _noise_quanta(observed_values, base_values, column), 0)
        _check_noise_recorded(
            part, column, q, observed_values, base_values, split_valid, split_rows, split_scen_ids, split_ids
        )
        quanta[column] = q
        changed |= np.any(q != 0, axis=1)
    rows = np.flatnonzero(changed)
    if rows.size == 0:
        return None
    take = pa.array(rows)
    observed = split_valid[rows]
    source_ids = parent_ids.take(pa.array(source[rows]))
    switch_rows = switch[rows]
    columns: dict[str, pa.Array] = {
        "part": pa.array([part] * rows.size, pa.string()),
        "scenario_id": split_scen_ids.take(take),
        "track_id": split_ids.take(take),
        "track_index": pa.array(split_index[rows].astype(np.int32)),
        "source_track_id": source_ids,
        "switch_step": pa.array(switch_rows.astype(np.int16), mask=switch_rows < 0),
        "observed": binary_rows(observed),
    }
    for column in NOISE_COLUMNS:
        columns[f"noise_{column}"] = _noise_lists(quanta[column][rows], observed)
    return pa.Table.from_arrays([columns[f.name] for f in MASK_SCHEMA], schema=MASK_SCHEMA)


def export_mask(
    split: Dataset | Path | str,
    out: Path | str,
    *,
    parent: Dataset | Path | str | None = None,
    progress: bool | None = None,
) -> ExportSummary:
    """Write the mask file of ``split`` to ``out`` (``rmpdata splits export``).

    Args:
        split: a split made by ``rmpdata mask`` (or ``splits apply``).
        out: the mask file to write (atomically).
        parent: the split's parent dataset (default: the path its manifest records). It must be the
            dataset the split was made from (same manifest hash): the mask file pins its content.
        progress: a progress bar over parts (``None``: only on a terminal).

    Raises:
        RmpdataError when ``split`` is not a split, or the parent is missing or not the split's parent.
    """
    if Path(out).is_dir():
        raise RmpdataError(
            f"{out}: is a directory; -o names the mask file to write (e.g. {Path(out) / 'mask.parquet'})"
        )
    split = split if isinstance(split, Dataset) else open_dataset(split)
    manifest = split.manifest
    if not split.is_split or manifest.get("stage") != MASK_STAGE or "masking" not in manifest:
        raise RmpdataError(f"{split.path}: not a masking split (made by rmpdata mask)")
    recorded = manifest.get("parent") or {}
    parent_path = as_path(parent.path if isinstance(parent, Dataset) else parent) if parent else None
    if parent_path is None:
        if not recorded.get("path"):
            raise RmpdataError(
                f"{split.path}: the manifest names no parent; pass the parent dataset (--parent)"
            )
        parent_path = as_path(recorded["path"])
    if not (parent_path / "manifest.json").is_file():
        raise RmpdataError(f"{parent_path}: the split's parent dataset is not there; pass it with --parent")
    parent_ds = open_dataset(parent_path)
    if not made_from(manifest, parent_ds):
        raise RmpdataError(
            f"{parent_ds.path}: this is not the dataset {split.path} was made from (its manifest sha256 "
            f"differs, and so do its {'/'.join(PINNED_TABLES)} files or the split does not record them)"
        )
    if parent_ds.parts != split.parts:
        raise RmpdataError(f"{split.path}: its parts differ from its parent's {parent_ds.path}")
    rederived = Rederive.from_json(manifest["config"].get("kinematics")).columns
    pieces: list[pa.Table] = []
    parent_digests: dict[str, dict[str, str]] = {}
    split_digests: dict[str, str] = {}
    for part in tqdm(split.parts, unit="part", desc="export", disable=not show_progress(progress)):
        split_tables = split.read_part(part, ["scenarios", "agents"])
        names = [t for t in PINNED_TABLES if parent_ds.has_table(t)]
        parent_tables = parent_ds.read_part(part, names)
        parent_digests[part] = {name: content_digest(parent_tables[name]) for name in names}
        split_digests[part] = content_digest(split_tables["agents"])
        where = f"{split.path}/{part}"
        split_runs = scenario_runs(split_tables["scenarios"], split_tables["agents"], where)
        parent_runs = scenario_runs(
            parent_tables["scenarios"], parent_tables["agents"], f"{parent_ds.path}/{part}"
        )
        if [(r.first, r.end) for r in split_runs] != [(r.first, r.end) for r in parent_runs]:
            raise RmpdataError(f"{where}: its scenarios differ from the parent's")
        for rs, rp in zip(split_runs, parent_runs):
            table = _run_rows(
                part,
                rs,
                split_tables["agents"].slice(rs.row_start, rs.row_stop - rs.row_start),
                rp,
                parent_tables["agents"].slice(rp.row_start, rp.row_stop - rp.row_start),
                rederived,
            )
            if table is not None:
                pieces.append(table)
    rows = pa.concat_tables(pieces) if pieces else MASK_SCHEMA.empty_table()
    metadata = {
        "format": MASK_FORMAT,
        "version": MASK_VERSION,
        "config": manifest["config"],
        # The parent's file hashes describe the exporter's copy, not the recipient's: apply records its own.
        "masking": {
            k: v for k, v in manifest["masking"].items() if k not in ("realised", "parent_files_sha256")
        },
        "realised": manifest["masking"].get("realised"),
        "source": manifest.get("source"),
        "parts": split.parts,
        "parent": {"manifest_sha256": recorded.get("manifest_sha256"), "content_sha256": parent_digests},
        "split": {"agents_content_sha256": split_digests},
    }
    rows = rows.replace_schema_metadata({METADATA_KEY: json.dumps(metadata, sort_keys=True).encode()})
    out = Path(out)
    write_parquet_atomic(rows, out)
    return ExportSummary(path=out, bytes=out.stat().st_size, tracks=rows.num_rows, split=split.path)


def _set_observation(batch: TrackBatch, run: ScenarioRun, rows: pl.DataFrame, where: str) -> int:
    """Set a batch's observation (valid, switch steps, noise) from the mask rows of its scenarios.

    Returns:
        The number of mask rows used.
    """
    h = batch.history_steps
    if rows.height == 0:
        return 0
    scenario_ids = pa.array(run.scenario_ids, pa.string())
    keys = pl.DataFrame(
        {
            "scen": batch.track_scenario,
            "source_track_id": pl.from_arrow(batch.track_ids),
            "pos": np.arange(batch.num_tracks),
        }
    )
    scen = pc.index_in(rows["scenario_id"].to_arrow(), value_set=scenario_ids).to_numpy(zero_copy_only=False)
    joined = rows.with_columns(pl.Series("scen", scen.astype(np.int64))).join(
        keys, on=["scen", "source_track_id"], how="left", maintain_order="left"
    )
    if joined["pos"].null_count():
        raise InputError("the mask file names a track the dataset does not have", file=where)
    pos = joined["pos"].to_numpy()
    observed = unpack_rows(joined["observed"].to_arrow(), h, where)
    if np.any(observed & ~batch.base_valid[pos]):
        raise InputError("the mask file marks a step observed that the dataset does not observe", file=where)
    switch = joined["switch_step"].fill_null(-1).to_numpy().astype(np.int64)
    is_fragment = switch >= 0
    originals = ~is_fragment
    batch.valid[pos[originals]] = observed[originals]
    if is_fragment.any():
        batch.valid[pos[is_fragment]] |= observed[is_fragment]
        batch.switch_step[pos[is_fragment]] = switch[is_fragment].astype(np.int32)
    for column in NOISE_COLUMNS:
        lists = joined[f"noise_{column}"].to_arrow()
        if isinstance(lists, pa.ChunkedArray):
            lists = lists.combine_chunks()
        if lists.null_count == len(lists):
            continue
        present = lists.is_valid().to_numpy(zero_copy_only=False)
        counts = pc.list_value_length(lists).fill_null(0).to_numpy(zero_copy_only=False)
        if np.any(counts[present] != observed[present].sum(axis=1)):
            raise InputError(f"noise_{column} lists do not match the observed steps", file=where)
        row_index, step_index = np.nonzero(observed & present[:, None])
        values = lists.filter(pa.array(present)).flatten().to_numpy(zero_copy_only=False).astype(np.int64)
        target = batch.noise_array(column)
        target[pos[row_index], step_index] += values
    return joined.height


def _build_applied_part(task: PartTask, skip_corrupt: bool) -> PartOutput:
    """Worker: rebuild one split part from the recipient's parent part and the mask file's rows."""
    options = task.options
    parent = open_dataset(options["parent"])
    mask_file = options["mask_file"]
    where = f"{mask_file} ({task.part})"
    tables = parent.read_part(task.part, ["scenarios", "agents"])
    rows = pl.from_arrow(pq.read_table(mask_file, filters=[("part", "=", task.part)]))
    assert isinstance(rows, pl.DataFrame)  # a table, not an array, gives a DataFrame
    used = [0]

    def corrupt(batch: TrackBatch, run: ScenarioRun) -> None:
        run_rows = rows.filter(pl.col("scenario_id").is_in(run.scenario_ids))
        used[0] += _set_observation(batch, run, run_rows, where)

    out, figures = build_split_part(
        tables,
        int(options["seed"]),
        corrupt,
        where=where,
        rederive=Rederive.from_json(options.get("kinematics")),
    )
    if used[0] != rows.height:
        raise InputError(
            f"{rows.height - used[0]} mask rows name scenarios the dataset part does not have", file=where
        )
    digest = content_digest(out["agents"])
    if digest != options["agents_content_sha256"]:
        raise InputError(
            f"the rebuilt split's agents differ from the exported split (content sha256 {digest[:16]}..., "
            f"expected {options['agents_content_sha256'][:16]}...)",
            file=where,
        )
    return PartOutput(tables=out, copies=copied_files(parent, task.part), extra={"masking": figures})


def apply_mask(
    mask_file: Path | str,
    dataset: Dataset | Path | str,
    out: AnyPath | str,
    *,
    workers: int = 1,
    progress: bool | None = None,
    overwrite: bool = False,
    engine: EngineLike = None,
) -> MaskSummary:
    """Rebuild the split a mask file describes from ``dataset`` at ``out`` (``rmpdata splits apply``).

    Every part of ``dataset`` is checked against the content digests of the split's parent first;
    any difference refuses (naming the part and table) before anything is written. Each rebuilt part
    is verified against the exported split's agents digest. ``dataset`` and ``out`` may be object-store
    URIs; with ``engine="ray"`` the mask file must be readable at the same path by every node.
    """
    mask_file = Path(mask_file)
    metadata = read_mask_metadata(mask_file)
    dataset = dataset if isinstance(dataset, Dataset) else open_dataset(dataset)
    out = as_path(out)
    check_output_path(dataset, out)
    if dataset.parts != metadata["parts"]:
        raise RmpdataError(
            f"{dataset.path} is not the split's parent: it has parts {dataset.parts[:3]}... "
            f"({len(dataset.parts)}), the mask file expects {len(metadata['parts'])}; refusing to apply"
        )
    check_mask_size(mask_file, dataset)
    expected = metadata["parent"]["content_sha256"]
    for part, got in all_part_digests(dataset, workers, progress, engine):
        for table, digest in expected[part].items():
            if got.get(table) != digest:
                raise RmpdataError(
                    f"{dataset.path} is not the split's parent: {table}/{part} content differs "
                    f"(sha256 {str(got.get(table))[:16]}..., expected {digest[:16]}...); refusing to apply"
                )
    config = metadata["config"]
    pipeline = Pipeline.from_dict(config["pipeline"], source=str(mask_file))
    seed = int(config["seed"])
    agents_digests = metadata["split"]["agents_content_sha256"]
    tasks = parent_part_tasks(
        dataset,
        dataset.parts,
        lambda part: {
            "parent": str(dataset.path),
            "mask_file": str(mask_file),
            "seed": seed,
            # A mask file of a split made before the kinematics rule has none: nothing is re-derived.
            "kinematics": config.get("kinematics"),
            "agents_content_sha256": agents_digests[part],
        },
    )
    mask_sha = sha256_file(mask_file)
    recipient_files = parent_file_hashes(dataset)

    def finalize_extra(part_records: list[dict[str, Any]]) -> dict[str, Any]:
        total = add_figures(r.get("masking", {}) for r in part_records)
        masking = dict(metadata["masking"])
        masking["parent_manifest_sha256"] = metadata["parent"]["manifest_sha256"]
        masking["parent_files_sha256"] = recipient_files
        masking["realised"] = summarise(total)
        return {"masking": masking, "mask_file": {"path": str(mask_file), "sha256": mask_sha}}

    return run_split_stage(
        tasks,
        _build_applied_part,
        out,
        parent=dataset,
        source=metadata.get("source") or dataset.source,
        config=config,
        pipeline=pipeline,
        seed=seed,
        finalize_extra=finalize_extra,
        workers=workers,
        progress=progress,
        overwrite=overwrite,
        engine=engine,
    )
