"""Split files of the field, read so that numbers on real ShapeNet are on the split peers report.

Formats (checked against the projects' own files):

- ours, ``ROOT/split.json``: ``{"train": {synset: [ids]}, "val": {...}, "test": {...}}``, written by
  :func:`psvh.data.generate.generate_dataset`.
- Pix2Vox / Pix2Vox++ (hzxie/Pix2Vox ``datasets/ShapeNet.json``, read by ``utils/data_loaders.py``): a list of
  ``{"taxonomy_id": synset, "taxonomy_name": ..., "baseline": {...}, "train": [ids], "val": [ids],
  "test": [ids]}``. Pix2Vox skips listed models whose voxel file is missing with a warning; so do we, and we
  count them. A file without ``"val"`` gets a validation set carved from the end of its sorted train ids by
  the protocol rule (:data:`psvh.data.split.VAL_FRACTION`), so test is never touched.
- 3D-R2N2 (chrischoy/3D-R2N2) ships no per-category split lists: ``lib/data_io.py: category_model_id_pair``
  slices each category's ``model_list`` (a ``models.txt`` inside the user's ShapeNetCore folder) at 80 %.
  That rule is :mod:`psvh.data.split`; there is no file to read.

Precedence (:func:`psvh.data.datamodule.R2N2DataModule._load_split`): ``ROOT/split.json`` > a Pix2Vox file
(``data.split_file``, or ``ROOT/ShapeNet.json``) > the protocol rule.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

from psvh.data.r2n2 import R2N2Error
from psvh.data.split import VAL_FRACTION

log = logging.getLogger(__name__)

SPLITS = ("train", "val", "test")
Split = dict[str, dict[str, list[str]]]


def read_ours(path: Path) -> Split:
    """``ROOT/split.json`` as ``{split: {synset: ids}}``; R2N2Error naming the file when it is malformed."""
    try:
        split = json.loads(Path(path).read_text())
        return {s: {k: list(v) for k, v in split[s].items()} for s in SPLITS}
    except (json.JSONDecodeError, KeyError, AttributeError, TypeError) as exc:
        raise R2N2Error(f"{path}: not a valid split file ({exc}); delete it to use the 3D-R2N2 protocol "
                        "split") from exc


def read_pix2vox(path: Path, synsets: list[str]) -> tuple[Split, bool]:
    """A Pix2Vox ``ShapeNet.json`` restricted to ``synsets``.

    Returns:
        (split, val_carved): ``{split: {synset: ids}}`` in the file's id order, and whether val was carved
        from train because an entry has no ``"val"`` list (the last ``max(1, floor(0.1 n))`` sorted train ids,
        taken out of train; none when train has < 2 ids).

    Raises:
        R2N2Error naming the file: not a list of taxonomy entries, an entry without ``train``/``test``, a
        requested synset absent from the file, or an id in two splits.
    """
    path = Path(path)
    try:
        entries = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise R2N2Error(f"{path}: cannot read the Pix2Vox split file ({exc})") from exc
    if not isinstance(entries, list) or not all(isinstance(e, dict) and "taxonomy_id" in e for e in entries):
        raise R2N2Error(f"{path}: expected a Pix2Vox ShapeNet.json (a list of {{taxonomy_id, train, val, test}}), "
                        f"got {type(entries).__name__}")
    by_synset = {str(e["taxonomy_id"]): e for e in entries}
    absent = [s for s in synsets if s not in by_synset]
    if absent:
        raise R2N2Error(f"{path}: no entry for synset(s) {absent} (the file lists {sorted(by_synset)}); "
                        "drop those categories or set data.split_file to a file that lists them")
    out: Split = {s: {} for s in SPLITS}
    carved = False
    for synset in synsets:
        entry = by_synset[synset]
        missing = [k for k in ("train", "test") if not isinstance(entry.get(k), list)]
        if missing:
            raise R2N2Error(f"{path}: entry {synset} has no list {missing}")
        train, test = [str(m) for m in entry["train"]], [str(m) for m in entry["test"]]
        if isinstance(entry.get("val"), list):
            val = [str(m) for m in entry["val"]]
        else:
            carved = True
            ordered = sorted(train)
            n_val = max(1, int(VAL_FRACTION * len(ordered))) if len(ordered) >= 2 else 0
            val = ordered[len(ordered) - n_val:]
            train = [m for m in train if m not in set(val)]
        parts = {"train": train, "val": val, "test": test}
        for a, b in (("train", "val"), ("train", "test"), ("val", "test")):
            both = set(parts[a]) & set(parts[b])
            if both:
                raise R2N2Error(f"{path}: synset {synset} lists {len(both)} id(s) in both {a} and {b} "
                                f"(e.g. {sorted(both)[0]}); such a split is not held out")
        out["train"][synset], out["val"][synset], out["test"][synset] = train, val, test
    if carved:
        log.warning("%s has no 'val' list for some categories: val = the last %d %% of their sorted train ids "
                    "(taken out of train, as the protocol split does); test is the file's", path,
                    round(100 * VAL_FRACTION))
    return out, carved


def reconcile(split: Split, on_disk: dict[str, set[str]], source: str) -> dict[str, int]:
    """Compare a split with the models on disk, warning with counts; the split itself is left as read (so its
    hash names the file's split) and the data module uses only the models present.

    Args:
        split: ``{split: {synset: ids}}``.
        on_disk: synset -> the model ids scanned in the tree.
        source: the split's name for the messages.

    Returns:
        ``{"split_listed_missing": n, "split_unlisted_on_disk": m}``.
    """
    listed = {(s, m) for ids_by in split.values() for s, ids in ids_by.items() for m in ids}
    present = {(s, m) for s, ids in on_disk.items() for m in ids}
    missing, unlisted = sorted(listed - present), sorted(present - listed)
    if missing:
        log.warning("%s: %d listed model(s) are not in the tree (or were left out as bad), e.g. %s/%s; the "
                    "numbers are on the %d listed models present, not the full split", source, len(missing),
                    *missing[0], len(listed) - len(missing))
    if unlisted:
        log.warning("%s: %d model(s) in the tree are in no split and are not used, e.g. %s/%s", source,
                    len(unlisted), *unlisted[0])
    return {"split_listed_missing": len(missing), "split_unlisted_on_disk": len(unlisted)}
