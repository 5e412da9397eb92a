"""Issue 17, item 10: a part damaged in place (same size) is caught by its Parquet page checksums in every
stage that reads it, instead of flowing into derived tables."""

from __future__ import annotations

from pathlib import Path

import pyarrow.parquet as pq
import pytest
from masking_helpers import make_tables, write_dataset

from rmpdata.cli import main
from rmpdata.dataset import read_parquet
from rmpdata.dataset.validate import validate
from rmpdata.errors import InputError


def _flip_inside_page(path: Path, column: str) -> None:
    """Flip one bit near the end of ``column``'s chunk: inside its data page's payload, where (zstd or not)
    a value can silently change unless the page CRC is checked."""
    meta = pq.ParquetFile(path).metadata
    names = [meta.schema.column(i).name for i in range(meta.num_columns)]
    chunk = meta.row_group(0).column(names.index(column))
    back = min(100, chunk.total_compressed_size // 3)
    data = bytearray(path.read_bytes())
    data[chunk.data_page_offset + chunk.total_compressed_size - back] ^= 0x01
    path.write_bytes(bytes(data))


@pytest.fixture()
def rotten(tmp_path) -> tuple[Path, Path]:
    ds = write_dataset(tmp_path / "ds", make_tables(20, tracks=10, num_steps=20, current_step=10))
    agents = ds / "agents" / "part-00000.parquet"
    size = agents.stat().st_size
    before = pq.ParquetFile(agents).read(columns=["vx"]).column("vx")
    for column in ("vx", "x", "step"):  # a column each stage reads: relative x, stats and info step
        _flip_inside_page(agents, column)
    assert agents.stat().st_size == size
    # Without the checksum the damage reads as other numbers (this is what reached derived tables).
    assert not pq.ParquetFile(agents).read(columns=["vx"]).column("vx").equals(before)
    return ds, agents


def test_every_part_is_written_with_page_checksums_and_plain_readers_still_read_it(rotten, tmp_path):
    clean = write_dataset(tmp_path / "clean", make_tables(2, tracks=3, num_steps=12, current_step=5))
    for file in clean.rglob("*.parquet"):
        assert pq.ParquetFile(file, page_checksum_verification=True).read().num_rows > 0
    ds, agents = rotten
    with pytest.raises(InputError, match="CRC checksum verification failed") as info:
        read_parquet(agents)
    assert info.value.file == str(agents)


@pytest.mark.parametrize(
    "command",
    [
        ["stats", "{ds}", "-o", "{tmp}/report", "--quiet", "--no-plots"],
        ["relative", "{ds}", "--quiet"],
        ["info", "{ds}"],
    ],
)
def test_stages_that_read_a_damaged_part_fail_naming_it(rotten, tmp_path, capsys, command):
    ds, agents = rotten
    before = (ds / "manifest.json").read_bytes()
    args = [a.format(ds=ds, tmp=tmp_path) for a in command]
    assert main(args) == 1
    err = capsys.readouterr().err
    assert str(agents) in err and "CRC checksum verification failed" in err and "Traceback" not in err
    assert (ds / "manifest.json").read_bytes() == before  # relative added nothing
    assert not (tmp_path / "report").exists()


def test_mask_and_validate_report_the_damaged_part(rotten, tmp_path, capsys):
    ds, agents = rotten
    problems = validate(ds, raise_on_error=False)
    assert any("agents/part-00000.parquet" in p and "CRC checksum verification failed" in p for p in problems)
    assert (
        main(
            ["mask", str(ds), "-o", str(tmp_path / "split"), "--preset", "rmp70", "--no-validate", "--quiet"]
        )
        == 1
    )
    assert "FAILED part-00000" in capsys.readouterr().out  # the part's failure is in the manifest
    failure = (tmp_path / "split" / "manifest.json").read_text()
    assert str(agents) in failure and "CRC checksum verification failed" in failure
