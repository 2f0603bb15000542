"""The model config (models/configs/*.yaml) as nested dicts, with the derived sizes."""

from ruamel.yaml import YAML


class Config:
    def __init__(self, d):
        self.d = d
        g = d["grid"]
        self.grid = g
        self.pillar_cols = round((g["x_max_m"] - g["x_min_m"]) / g["voxel_m"])
        self.pillar_rows = round((g["y_max_m"] - g["y_min_m"]) / g["voxel_m"])
        self.cols = self.pillar_cols // g["feature_stride"]
        self.rows = self.pillar_rows // g["feature_stride"]
        self.res = g["voxel_m"] * g["feature_stride"]
        a = d["anchors"]
        self.anchors_per_cell = len(a["sizes"]) * len(a["rotations_deg"])

    def __getitem__(self, k):
        return self.d[k]


def load(path):
    with open(path) as f:
        return Config(YAML(typ="safe").load(f))
