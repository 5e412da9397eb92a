"""The dataset format: schema, reader, writer, the dense agent grid, validation and summaries.

A dataset is a directory of Parquet parts and a manifest (see ``docs/architecture.md``). This package is
the only place that knows how that directory is laid out:

- :mod:`rmpdata.dataset.schema`: tables, columns, types, vocabularies;
- :mod:`rmpdata.dataset.reader`: :func:`open_dataset`, :class:`Dataset`, manifests and lineage;
- :mod:`rmpdata.dataset.writer`: atomic part files and :class:`DatasetWriter`;
- :mod:`rmpdata.dataset.grid`: the one dense-grid reader and check (observed span, gaps);
- :mod:`rmpdata.dataset.lane_graph`: the ``lane_graph`` table (build, check, figures, edge arrays);
- :mod:`rmpdata.dataset.validate` and :mod:`rmpdata.dataset.info`.

The names below are re-exported so that ``from rmpdata.dataset import open_dataset`` keeps working.
"""

from rmpdata.dataset.reader import (
    LOCK_NAME,
    MANIFEST_NAME,
    PART_RECORDS_DIR,
    Dataset,
    Scene,
    canonical_json,
    changed_input,
    check_part_name,
    check_table_name,
    config_hash,
    dataset_file,
    input_fingerprints,
    manifest_path_problems,
    manifest_sha256,
    open_dataset,
    part_name,
    part_record_problems,
    read_frame,
    read_manifest,
    read_parquet,
    read_parquet_schema,
    scenario_row_slices,
    sha256_file,
    verify_part_record,
)
from rmpdata.dataset.writer import (
    DatasetWriter,
    OutputLock,
    add_table,
    add_table_files,
    atomic_write_bytes,
    atomic_write_json,
    copy_table_file,
    derived_file_stem,
    disk_full_error,
    is_disk_full,
    parquet_write_options,
    remove_temporaries,
    write_parquet_atomic,
    write_part_files,
    write_part_record,
    write_table_file,
    write_table_stream,
)

__all__ = [
    "MANIFEST_NAME",
    "PART_RECORDS_DIR",
    "LOCK_NAME",
    "Dataset",
    "DatasetWriter",
    "OutputLock",
    "Scene",
    "add_table",
    "add_table_files",
    "derived_file_stem",
    "atomic_write_bytes",
    "atomic_write_json",
    "canonical_json",
    "changed_input",
    "check_part_name",
    "check_table_name",
    "config_hash",
    "copy_table_file",
    "dataset_file",
    "disk_full_error",
    "input_fingerprints",
    "is_disk_full",
    "manifest_path_problems",
    "manifest_sha256",
    "open_dataset",
    "parquet_write_options",
    "part_name",
    "part_record_problems",
    "read_frame",
    "read_manifest",
    "read_parquet",
    "read_parquet_schema",
    "remove_temporaries",
    "scenario_row_slices",
    "sha256_file",
    "verify_part_record",
    "write_parquet_atomic",
    "write_part_files",
    "write_part_record",
    "write_table_file",
    "write_table_stream",
]
