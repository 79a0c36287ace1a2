"""The 3D-R2N2 protocol split, the one rule for every R2N2 tree: the generator writes it into ``split.json``
(:func:`psvh.data.generate.generate_dataset`) and the data module applies it to a tree without one
(:func:`psvh.data.datamodule.protocol_split`), so a generated tree and a real one are split alike.

3D-R2N2 (Choy et al. 2016, ``lib/data_io.py: category_model_id_pair``) sorts each category's model ids and
slices them at ``int(n * 0.8)`` (a floor): the first part trains (``TRAIN.DATASET_PORTION = [0, 0.8]``), the rest
tests (``TEST.DATASET_PORTION = [0.8, 1]``); it has no validation set. This rule keeps that floor and adds two
things for tiny categories and for checkpoint selection: at least one train and one test id when a category has
≥ 2 models, and a validation set cut from the end of the train ids.
"""

from __future__ import annotations

TRAIN_FRACTION = 0.8  # 3D-R2N2's train portion of each category's sorted ids
VAL_FRACTION = 0.1    # of the train ids, held out for validation (not in 3D-R2N2)


def split_ids(ids_per_synset: dict[str, list[str]]) -> dict[str, dict[str, list[str]]]:
    """Split each category's model ids into train / val / test.

    Per synset: sorted ids; the first ``n_train = floor(0.8 n)`` train, clamped to ``[1, n - 1]`` when
    ``n ≥ 2`` (``n = 1``: the one id trains, no test); the rest test. val = the last
    ``max(1, floor(0.1 n_train))`` train ids, removed from train (no val when ``n_train < 2``, which would
    leave no train id). For 20 models: 15 train, 1 val, 4 test.

    Args:
        ids_per_synset: synset -> its model ids, any order.

    Returns:
        ``{"train": {synset: ids}, "val": {...}, "test": {...}}``, synsets in sorted order, ids sorted.
    """
    out: dict[str, dict[str, list[str]]] = {"train": {}, "val": {}, "test": {}}
    for synset, ids in sorted(ids_per_synset.items()):
        ids = sorted(ids)
        n = len(ids)
        n_train = n if n < 2 else min(max(int(TRAIN_FRACTION * n), 1), n - 1)
        train, test = ids[:n_train], ids[n_train:]
        n_val = max(1, int(VAL_FRACTION * n_train)) if n_train >= 2 else 0
        out["train"][synset] = train[:n_train - n_val]
        out["val"][synset] = train[n_train - n_val:]
        out["test"][synset] = test
    return out
