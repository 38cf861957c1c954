"""Read an xvc catalogue from Python: tables as pandas DataFrames, visible sets decoded, and a PyTorch
Dataset over the extracted crop pairs.

    import sys; sys.path.insert(0, "/path/to/xvc/scripts")
    import xvc_catalogue as xc
    cat = xc.Catalogue("work/catalogue.sqlite")
    pairs = cat.pairs(selected=True)          # DataFrame: dataset, scene, image paths, iou, angle, score
    ids = cat.visible_ids(image_id=12)        # numpy uint64 array of the image's visible point ids
    ds = xc.CropPairsDataset(cat)             # torch Dataset: (crop1, crop2, info), crops (3, 256, 256)
                                              # float tensors in [0, 1], info a dict of the crop's row

Needs numpy and pandas (Debian: python3-numpy python3-pandas); the Dataset needs torch and Pillow
(python3-torch python3-pil). The catalogue is opened read-only; the schema is docs/catalogue.md.
"""

import os
import sqlite3
import urllib.parse

import numpy as np

SCHEMA_VERSIONS = (4, 5, 6)  # versions this reader knows (5: crop paths relative; 6: projected judge)


def decode_ids(blob):
    """Decode a visibility blob: unsigned LEB128 varints of the deltas of sorted ids (first absolute).

    Returns a numpy uint64 array of the ids, sorted.
    """
    data = np.frombuffer(bytes(blob), dtype=np.uint8)
    if data.size == 0:
        return np.zeros(0, dtype=np.uint64)
    if data[-1] & 0x80:
        raise ValueError("visibility blob ends inside a varint (truncated)")
    ends = np.flatnonzero((data & 0x80) == 0)  # the last byte of each varint
    starts = np.concatenate(([0], ends[:-1] + 1))
    lengths = ends - starts + 1
    if lengths.max() > 10:
        raise ValueError("visibility blob holds a varint longer than 10 bytes")
    values = np.zeros(ends.size, dtype=np.uint64)
    for k in range(int(lengths.max())):  # byte k of every varint long enough
        has = lengths > k
        byte = data[starts[has] + k].astype(np.uint64) & np.uint64(0x7F)
        values[has] |= byte << np.uint64(7 * k)
    return np.cumsum(values, dtype=np.uint64)


def iou(ids1, ids2):
    """|V1 ∩ V2| / |V1 ∪ V2| of two sorted id arrays, as the overlap stage computes it."""
    common = np.intersect1d(ids1, ids2, assume_unique=True).size
    union = ids1.size + ids2.size - common
    return common / union if union else 0.0


class Catalogue:
    """One catalogue file, read-only. Every method returns fresh pandas DataFrames."""

    def __init__(self, path):
        if not os.path.isfile(path):
            raise FileNotFoundError(f"{path}: no such catalogue")
        self.path = os.path.abspath(path)
        # Read-only; where nothing may be written beside the file (a read-only file or folder:
        # SQLite's WAL mode needs a -shm file there) it is opened as immutable, as xvc's stages do.
        writable = os.access(self.path, os.W_OK) and os.access(os.path.dirname(self.path), os.W_OK)
        uri = "file:" + urllib.parse.quote(self.path) + ("?mode=ro" if writable else "?immutable=1")
        self.db = sqlite3.connect(uri, uri=True)
        try:
            row = self.db.execute("SELECT value FROM meta WHERE key = 'schema_version'").fetchone()
        except sqlite3.OperationalError as error:
            if "no such table" in str(error):
                raise ValueError(f"{path}: not an xvc catalogue (no meta table)") from None
            raise OSError(f"{path}: cannot read the catalogue: {error}") from None
        except sqlite3.DatabaseError as error:
            raise ValueError(f"{path}: not an xvc catalogue ({error})") from None
        if row is None:
            raise ValueError(f"{path}: not an xvc catalogue (no schema version in its meta table)")
        try:
            version = int(row[0])
        except ValueError:
            raise ValueError(f"{path}: not an xvc catalogue (schema version {row[0]!r})") from None
        if version not in SCHEMA_VERSIONS:
            raise ValueError(f"{path}: schema version {version}; this reader knows {SCHEMA_VERSIONS}")
        self.schema_version = version

    def close(self):
        self.db.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def sql(self, query, params=()):
        """Any read query as a DataFrame."""
        import pandas as pd
        return pd.read_sql_query(query, self.db, params=params)

    def table(self, name):
        """A whole table (datasets, scenes, images, pairs, crop_pairs, crops, stage_runs, ...)."""
        names = set(self.sql("SELECT name FROM sqlite_master WHERE type = 'table'")["name"])
        if name not in names:
            raise KeyError(f"{self.path}: no table {name!r} (tables: {', '.join(sorted(names))})")
        return self.sql(f'SELECT * FROM "{name}"')

    def images(self):
        """Images with dataset and scene names, absolute paths and camera centres (C = -R^T t)."""
        df = self.sql(
            "SELECT i.*, s.name AS scene, d.name AS dataset, d.root FROM images i "
            "JOIN scenes s USING (scene_id) JOIN datasets d USING (dataset_id) ORDER BY i.image_id")
        q = df[["qw", "qx", "qy", "qz"]].to_numpy(dtype=np.float64).reshape(-1, 4)
        t = df[["tx", "ty", "tz"]].to_numpy(dtype=np.float64).reshape(-1, 3)
        rotations = quaternions_to_matrices(q)
        centres = -np.einsum("nji,nj->ni", rotations, t).reshape(-1, 3)
        df["cx_world"], df["cy_world"], df["cz_world"] = centres[:, 0], centres[:, 1], centres[:, 2]
        df["abs_path"] = [os.path.join(r, p) for r, p in zip(df["root"], df["path"])]
        return df

    def pairs(self, selected=None):
        """Candidate pairs with names and image paths; selected=True/False filters."""
        where = "" if selected is None else f"WHERE p.selected = {1 if selected else 0}"
        return self.sql(
            "SELECT p.*, s.name AS scene, d.name AS dataset, d.root, a.path AS image1, b.path AS image2 "
            "FROM pairs p JOIN scenes s USING (scene_id) JOIN datasets d USING (dataset_id) "
            "JOIN images a ON a.image_id = p.image1_id JOIN images b ON b.image_id = p.image2_id "
            f"{where} ORDER BY p.pair_id")

    def crops(self):
        """Crop pairs with their pair's scores and image paths, extracted files resolved."""
        df = self.sql(
            "SELECT c.*, p.iou, p.angle_deg, p.score, p.selected, s.name AS scene, d.name AS dataset, "
            "a.path AS image1, b.path AS image2, COALESCE(cp.reversed, 0) AS reversed "
            "FROM crops c JOIN pairs p USING (pair_id) JOIN scenes s ON s.scene_id = p.scene_id "
            "JOIN datasets d USING (dataset_id) JOIN images a ON a.image_id = p.image1_id "
            "JOIN images b ON b.image_id = p.image2_id LEFT JOIN crop_pairs cp ON cp.pair_id = c.pair_id "
            "ORDER BY c.crop_id")
        for column in ("path1", "path2"):
            df[column] = [self.resolve(p) for p in df[column]]
        return df

    def resolve(self, path):
        """An extracted file's path: absolute as stored, or relative to the catalogue's folder."""
        if path is None or (isinstance(path, float) and np.isnan(path)):
            return None
        return path if os.path.isabs(path) else os.path.join(os.path.dirname(self.path), path)

    def visible_ids(self, image_id):
        """The sorted visible point ids of one image (numpy uint64), or None without a visibility row."""
        row = self.db.execute("SELECT num_visible, point_ids FROM visibility WHERE image_id = ?",
                              (int(image_id),)).fetchone()
        if row is None:
            return None
        ids = decode_ids(row[1])
        if ids.size != row[0]:
            raise ValueError(f"{self.path}: image {image_id}: blob holds {ids.size} ids, "
                             f"num_visible says {row[0]}")
        return ids

    def visibility(self, scene_id=None):
        """{image_id: ids} for every image with a visible set (of one scene when scene_id is given)."""
        query = "SELECT v.image_id, v.num_visible, v.point_ids FROM visibility v"
        params = ()
        if scene_id is not None:
            query += " JOIN images i USING (image_id) WHERE i.scene_id = ?"
            params = (int(scene_id),)
        out = {}
        for image_id, count, blob in self.db.execute(query, params):
            ids = decode_ids(blob)
            if ids.size != count:
                raise ValueError(f"{self.path}: image {image_id}: blob holds {ids.size} ids, "
                                 f"num_visible says {count}")
            out[image_id] = ids
        return out


def quaternions_to_matrices(q):
    """Rotation matrices (n, 3, 3) of Hamilton quaternions (n, 4) in w, x, y, z order."""
    q = np.asarray(q, dtype=np.float64).reshape(-1, 4)
    if q.shape[0] == 0:
        return np.zeros((0, 3, 3))
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], axis=1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], axis=1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], axis=1),
    ], axis=1)


def _torch_dataset_base():
    try:
        import torch.utils.data
        return torch.utils.data.Dataset
    except ImportError:  # the tables work without torch
        return object


class CropPairsDataset(_torch_dataset_base()):
    """The extracted crop pairs of a catalogue as a map-style PyTorch Dataset.

    Item i: (crop1, crop2, info) with crop1/crop2 float32 tensors (3, 256, 256) in [0, 1] (or what
    `transform`, called on the two PIL images, returns) and info a dict of the crop's row (crop_id,
    pair_id, scene, iou, angle_deg, score, quality, ...). Only crops xvc-extract wrote are listed;
    `selected_only` keeps those of selected pairs (what training uses).
    """

    def __init__(self, catalogue, transform=None, selected_only=True):
        if isinstance(catalogue, str):
            catalogue = Catalogue(catalogue)
        df = catalogue.crops()
        df = df[df["path1"].notna() & df["path2"].notna()]
        if selected_only:
            df = df[df["selected"] == 1]
        self.rows = df.reset_index(drop=True)
        self.transform = transform

    def __len__(self):
        return len(self.rows)

    def __getitem__(self, index):
        from PIL import Image
        row = self.rows.iloc[index]
        with Image.open(row["path1"]) as a, Image.open(row["path2"]) as b:
            image1, image2 = a.convert("RGB"), b.convert("RGB")
        if self.transform is not None:
            crop1, crop2 = self.transform(image1, image2)
        else:
            import torch
            crop1 = torch.from_numpy(np.asarray(image1, dtype=np.float32) / 255.0).permute(2, 0, 1).contiguous()
            crop2 = torch.from_numpy(np.asarray(image2, dtype=np.float32) / 255.0).permute(2, 0, 1).contiguous()
        info = {k: row[k] for k in ("crop_id", "pair_id", "dataset", "scene", "iou", "angle_deg", "score",
                                    "quality", "rotation", "path1", "path2")}
        return crop1, crop2, info
