"""The sweep's results: ``sweep.parquet`` and ``sweep.csv`` (one row per variant) and ``sweep.png`` (a contact sheet
of the variants' last frames, each labelled with its values and status)."""

from __future__ import annotations

import io
import math
from pathlib import Path

from ..recorder import atomic_write_bytes

MEASURES = (
    "status",
    "unstable_step",
    "message",
    "wall_time_s",
    "ms_per_step",
    "steps",
    "frames_written",
    "particles",
    "max_speed",
    "compression",
    "density_error_mean",
    "leaks",
    "crossings_stopped",
    "force_on_cloth",
    "force_on_cloth_max",
    "final_sag",
)
"""The columns after the variant's values (``sweeps.worker`` says what each is, with its units)."""


COUNTS = ("steps", "frames_written", "particles", "leaks", "crossings_stopped")
"""Integer columns (nullable: no count without cloth, or for a variant not run)."""


def build_table(variants, rows: dict[int, dict], device: str):
    """A DataFrame, one row per variant in order: ``variant`` (index), ``id``, ``folder`` (relative to the sweep's
    folder), the varied keys, ``device`` (where it ran; ``device`` for a variant that did not), then MEASURES. A
    variant without a row has status ``not run``."""
    import pandas as pd

    records = []
    for v in variants:
        row = rows.get(v.index) or {"status": "not run"}
        record = {"variant": v.index, "id": v.id, "folder": f"runs/{v.id}", **v.params}
        record["device"] = row.get("device", device)
        record.update({k: row.get(k) for k in MEASURES})
        records.append(record)
    df = pd.DataFrame.from_records(records)
    df["unstable_step"] = df["unstable_step"].astype("Int64")
    df["message"] = df["message"].fillna("").astype(str)
    for name in MEASURES[3:]:
        kind = "Int64" if name in COUNTS else "float64"
        df[name] = pd.to_numeric(df[name], errors="coerce").astype(kind)
    return df


def write_tables(df, out: Path):
    """``out/sweep.parquet`` and ``out/sweep.csv``, each written whole under a temporary name and renamed."""
    buffer = io.BytesIO()
    df.to_parquet(buffer, index=False)
    atomic_write_bytes(Path(out) / "sweep.parquet", buffer.getvalue())
    atomic_write_bytes(Path(out) / "sweep.csv", df.to_csv(index=False).encode())


def _tile_label(record: dict, keys) -> list[str]:
    from .variants import format_value

    lines = [f"{k}={format_value(record[k])}" for k in keys]
    status = record["status"]
    if status == "unstable" and record.get("unstable_step") is not None:
        status = f"unstable at step {record['unstable_step']}"
    return [f"#{record['variant']}  {status}", *lines]


def contact_sheet(df, out: Path, keys, *, tile_width: int | None = None) -> Path:
    """``out/sweep.png``: each variant's ``preview.png`` (its last rendered frame) scaled to a tile, in rows of up to
    ``ceil(sqrt(n))`` (at most 10), with its index, status and values printed beneath; grey where none was rendered."""
    from PIL import Image, ImageDraw, ImageFont

    n = len(df)
    columns = max(1, min(10, math.ceil(math.sqrt(n))))
    width = tile_width or (320 if n <= 36 else 192)
    height = width * 3 // 4
    font = ImageFont.load_default(size=max(10, width // 24))
    line = int(font.size * 1.3)
    records = df.to_dict("records")
    label_lines = max(len(_tile_label(r, keys)) for r in records) if records else 1
    cell_h = height + line * label_lines + 8
    rows = math.ceil(n / columns)
    sheet = Image.new("RGB", (columns * (width + 8) + 8, rows * cell_h + 8), (255, 255, 255))
    draw = ImageDraw.Draw(sheet)
    for k, record in enumerate(records):
        x0, y0 = 8 + (k % columns) * (width + 8), 8 + (k // columns) * cell_h
        preview = Path(out) / record["folder"] / "preview.png"
        try:
            with Image.open(preview) as image:
                tile = image.convert("RGB").resize((width, height), Image.LANCZOS)
        except (OSError, ValueError):
            tile = Image.new("RGB", (width, height), (200, 200, 200))
        sheet.paste(tile, (x0, y0))
        color = (0, 0, 0) if record["status"] == "ok" else (190, 30, 30)
        for j, text in enumerate(_tile_label(record, keys)):
            while len(text) > 4 and draw.textlength(text, font=font) > width:
                text = text[: max(4, len(text) - 4)] + "..."
            draw.text((x0, y0 + height + 2 + j * line), text, fill=color, font=font)
    buffer = io.BytesIO()
    sheet.save(buffer, format="PNG")
    path = Path(out) / "sweep.png"
    atomic_write_bytes(path, buffer.getvalue())
    return path
