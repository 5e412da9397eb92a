"""The dataset format: schema, reader, writer, the dense agent grid, validation and summaries.

A dataset is a directory of Parquet parts and a manifest (see ``docs/architecture.md``). This package is
the only place that knows how that directory is laid out:

- :mod:`rmpdata.dataset.schema`: tables, columns, types, vocabularies;
- :mod:`rmpdata.dataset.reader`: :func:`open_dataset`, :class:`Dataset`, manifests and lineage;
- :mod:`rmpdata.dataset.writer`: :class:`DatasetWriter` and :func:`add_table`, over
  :mod:`~rmpdata.dataset.atomic` (atomic files, temporaries, disk full), :mod:`~rmpdata.dataset.lock`
  (the output lock), :mod:`~rmpdata.dataset.table_files` (one table's Parquet file of a part) and
  :mod:`~rmpdata.dataset.part_records` (part records with input fingerprints);
- :mod:`rmpdata.dataset.grid`: the one dense-grid reader and check (observed span, gaps);
- :mod:`rmpdata.dataset.lane_graph`: the ``lane_graph`` table (build, check, figures, edge arrays);
- :mod:`rmpdata.dataset.validate` and :mod:`rmpdata.dataset.info`.

The names below are re-exported so that ``from rmpdata.dataset import open_dataset`` keeps working.
"""

from rmpdata.dataset.atomic import (
    atomic_write_bytes,
    atomic_write_json,
    disk_full_error,
    is_disk_full,
    remove_temporaries,
)
from rmpdata.dataset.lock import OutputLock
from rmpdata.dataset.part_records import (
    changed_input,
    input_fingerprints,
    verify_part_record,
    write_part_files,
    write_part_record,
)
from rmpdata.dataset.reader import (
    LOCK_NAME,
    MANIFEST_NAME,
    PART_RECORDS_DIR,
    Dataset,
    Scene,
    canonical_json,
    check_part_name,
    check_table_name,
    config_hash,
    dataset_file,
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
)
from rmpdata.dataset.table_files import (
    copy_table_file,
    parquet_write_options,
    write_parquet_atomic,
    write_part_tables,
    write_table_file,
    write_table_stream,
)
from rmpdata.dataset.writer import DatasetWriter, add_table, add_table_files, derived_file_stem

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
    "write_part_tables",
    "write_table_file",
    "write_table_stream",
]
