"""A faster LeRobot dataset reader for windowed items (To = 2, T = 8); items unchanged.

`LdpPolicy.__init__` installs it, so the plain `lerobot-train --policy.type=ldp` command reads
its batches this way (set LDP_FAST_LOADER=0 to keep LeRobot's own reader). Other policies'
scripts can call `install_fast_loader()` themselves. `tests/test_hub.py` checks that the items
are identical to LeRobot's.
"""

from __future__ import annotations

import os


def install_requested() -> bool:
    return os.environ.get("LDP_FAST_LOADER", "1") != "0"


def install_fast_loader() -> bool:
    """Speed up LeRobot's delta_timestamps queries (To = 2, T = 8 windows); items unchanged.

    LeRobot 0.6.1 answers each windowed key with `hf_dataset[key][indices]`. Every
    `hf_dataset[key]` builds a new `datasets` Column, which deep-copies the Features of all
    columns (about 12 ms here), and the rows are then formatted through the generic
    formatter: a windowed item costs 100-200 ms, against a few ms without windows. This
    replaces DatasetReader._query_hf_dataset, for the image and float-vector keys, by direct
    Arrow access: float vectors are read once into a numpy array and indexed; images are
    taken from the Arrow column and decoded with PIL + ToTensor exactly as LeRobot does.
    Other keys, filtered (index-mapped) datasets and video keys keep LeRobot's own path.
    Idempotent; returns True when it installed the patch now.
    """
    import io

    import numpy as np
    import PIL.Image
    import torch
    from lerobot.datasets import dataset_reader
    from lerobot.datasets.io_utils import pil_to_chw_tensor

    cls = dataset_reader.DatasetReader
    if getattr(cls, "_ldp_fast_loader", False):
        return False
    original = cls._query_hf_dataset

    def _columns(self) -> dict:
        cache = self.__dict__.get("_ldp_columns")
        if cache is None or cache[0] is not self.hf_dataset:
            cache = (self.hf_dataset, {})
            self.__dict__["_ldp_columns"] = cache
        return cache[1]

    def _query_hf_dataset(self, query_indices: dict[str, list[int]]) -> dict:
        hf = self.hf_dataset
        if getattr(hf, "_indices", None) is not None:
            return original(self, query_indices)
        cols = _columns(self)
        rest, result = {}, {}
        for key, q_idx in query_indices.items():
            if key in self._meta.video_keys:
                continue
            ft = self._meta.features.get(key, {})
            shape = tuple(ft.get("shape", ()))
            rel = q_idx if self._absolute_to_relative_idx is None else [self._absolute_to_relative_idx[i] for i in q_idx]
            if ft.get("dtype") == "image" and key not in self._meta.depth_keys:
                col = cols.get(key)
                if col is None:
                    col = cols[key] = hf.data.column(key)
                # Windows are short and contiguous (padding repeats the edge row): a
                # zero-copy slice is much cheaper than `take` on a many-chunk column.
                lo, hi = min(rel), max(rel)
                cells = col.slice(lo, hi - lo + 1).to_pylist()
                decoded = {i: pil_to_chw_tensor(_open_image(cells[i - lo], PIL.Image, io)) for i in set(rel)}
                result[key] = torch.stack([decoded[i] for i in rel])
            elif ft.get("dtype") in ("float32", "float64") and len(shape) == 1 and shape[0] > 1:
                arr = cols.get(key)
                if arr is None:
                    flat = hf.data.column(key).combine_chunks().flatten().to_numpy(zero_copy_only=False)
                    arr = cols[key] = np.ascontiguousarray(flat.reshape(len(hf), shape[0]))
                result[key] = torch.from_numpy(arr[rel].copy())
            else:
                rest[key] = q_idx
        if rest:
            result.update(original(self, rest))
        return result

    cls._query_hf_dataset = _query_hf_dataset
    cls._ldp_fast_loader = True
    cls._ldp_original_query = original
    # lerobot-train's DataLoader workers are spawned: they unpickle the dataset in a fresh
    # interpreter where this patch is absent. Pickled readers rebuild through `_restore`,
    # which installs it there first.
    cls.__reduce_ex__ = _reduce_reader
    return True


def _reduce_reader(self, protocol):
    state = {k: v for k, v in self.__dict__.items() if k != "_ldp_columns"}
    return _restore, (type(self), state)


def _restore(cls, state):
    install_fast_loader()
    obj = cls.__new__(cls)
    obj.__dict__.update(state)
    return obj


def _open_image(cell: dict, pil_image, io):
    img = pil_image.open(io.BytesIO(cell["bytes"]))
    img.load()
    return img


def uninstall_fast_loader() -> None:
    from lerobot.datasets import dataset_reader

    cls = dataset_reader.DatasetReader
    if getattr(cls, "_ldp_fast_loader", False):
        cls._query_hf_dataset = cls._ldp_original_query
        cls._ldp_fast_loader = False
        del cls.__reduce_ex__  # back to object's
