"""A robot's layout: its JSON round trip, its checks, the sizes it gives the model, and how a dataset's
dataset.json records it (older datasets inferred from their keys)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from vtp.core.layout import Channels, Layout, LayoutError, generic_layout, to_si
from vtp.data.datamodule import ShardDataModule
from vtp.data.dataset_layout import MODALITIES_KEY, layout_of
from vtp.data.integrity import ManifestError, read_manifest
from vtp.data.normalization import Statistics
from vtp.inference.graph import input_specs
from vtp.model import PerceptionCVAE, PerceptionModule
from vtp.model.cvae import CVAEConfig
from vtp.model.heads import Heads
from vtp.model.module import DataSource
from vtp.sim.config import SimConfig
from vtp.sim.layout import FINGER, finger_layout

from conftest import TINY_MODEL


def test_the_default_scene_s_layout_is_the_finger_s_and_survives_json():
    layout = SimConfig().layout()
    assert layout == FINGER
    assert layout.dims == {"proprio": 23, "velocity": 23, "action": 3, "force": 20, "vision": 3, "flow": 2}
    assert layout.channel_names("proprio")[-3:] == ["q1", "q2", "q3"]
    assert [layout.proprio.names[i] for i in layout.commanded] == ["q1", "q2", "q3"]
    assert Layout.from_json(json.loads(json.dumps(layout.to_json()))) == layout
    keys = layout.sample_keys()
    assert keys["rgb.npy"] == (np.dtype(np.uint8), (64, 64, 3)) and keys["flow.npy"][1] == (64, 64, 2)
    assert keys["object_distance.npy"][1] == (20,)


def test_a_finger_of_twelve_links_and_a_96_pixel_camera():
    layout = finger_layout(12, 96)
    assert layout.dims["proprio"] == 15 and layout.dims["force"] == 12 and layout.image_size == 96
    assert layout.mirror.proprio[:4] == (1.0, -1.0, 1.0, -1.0) and layout.mirror.proprio[12] == -1.0
    assert layout.differences(FINGER) == ["proprio: 15 against 23 channels", "force: 12 against 20 channels",
                                          "camera: 96 against 64 pixels"]
    assert layout.differences(FINGER, ["vision"]) == ["camera: 96 against 64 pixels"]


@pytest.mark.parametrize("make, message", [
    (lambda: Layout(Channels((), ()), Channels(("a",), ("rad",))), "needs proprioception and an action"),
    (lambda: generic_layout(4, 2, None, None, flow=True), "flow is the camera image's"),
    (lambda: generic_layout(4, 2, 3, 64, False, units={"force": "mN"}), "not SI"),
    (lambda: generic_layout(4, 2, 3, 64, False, units={"proprio": "rad/s", "force": "m"}), "normal forces in N"),
    (lambda: Channels(("a", "a"), ("m", "m")), "repeat"),
])
def test_a_layout_that_cannot_describe_samples_is_refused_in_one_line(make, message):
    with pytest.raises(LayoutError, match=message) as err:
        make()
    assert "\n" not in str(err.value)


def test_units_convert_to_si_and_an_unknown_one_is_named():
    assert to_si("deg", "x") == ("rad", pytest.approx(np.pi / 180))
    assert to_si("mm", "x") == ("m", 1e-3) and to_si("N", "x") == ("N", 1.0)
    with pytest.raises(LayoutError, match=r"obs/joint_pos: unknown unit 'furlong'"):
        to_si("furlong", "obs/joint_pos")


def test_a_broken_modalities_entry_is_one_line_naming_where():
    with pytest.raises(LayoutError, match=r"^d/dataset.json: modalities: not a layout"):
        layout_of({MODALITIES_KEY: {"proprio": {"shape": [3]}}}, "d/dataset.json")
    with pytest.raises(LayoutError, match="records no .modalities."):
        layout_of({"keys": {}}, "d/dataset.json")


def test_dataset_json_records_the_layout_and_an_older_one_is_refused_in_one_line(tiny_data, tmp_path):
    manifest = json.loads((tiny_data / "dataset.json").read_text())
    assert Layout.from_json(manifest[MODALITIES_KEY]) == layout_of(manifest) == FINGER
    assert manifest["keys"]["rgb.npy"] == {"dtype": "uint8", "shape": [64, 64, 3]}
    older = {k: v for k, v in manifest.items() if k != MODALITIES_KEY}  # written before vtp recorded it
    with pytest.raises(LayoutError, match="records no 'modalities'"):
        layout_of(older)
    (tmp_path / "dataset.json").write_text(json.dumps({**older, "vtp_version": "0.0.9"}))
    with pytest.raises(ManifestError, match=r"a dataset of vtp 0\.0\.9 \(schema 2\), written before vtp recorded its "
                       r"layout \(modalities\).*regenerate it with `vtp data`") as err:
        read_manifest(tmp_path)
    assert "\n" not in str(err.value)


def test_the_network_is_sized_by_the_layout():
    robot = generic_layout(proprio=8, action=2, force=12, image_size=96, flow=True)
    cvae = PerceptionCVAE(CVAEConfig(["vision", "proprio"], ["proprio", "force", "flow"], **TINY_MODEL,
                                     heads=Heads(contact_weight=1.0)), robot)
    n = 3
    batch = {"vision": torch.randn(n, 3, 96, 96), "proprio": torch.randn(n, 8), "action": torch.randn(n, 2)}
    out = cvae(batch, sample=False)
    assert out.predictions["proprio"].shape == (n, 8) and out.predictions["force"].shape == (n, 12)
    assert out.predictions["flow"].shape == (n, 2, 96, 96) and out.contact.shape == (n, 12)
    specs = {s.name: s.shape for s in input_specs(["vision", "proprio", "velocity"], robot)}
    assert specs == {"rgb": (96, 96, 3), "proprio": (8,), "velocity": (8,), "action": (2,)}
    assert Statistics.identity(robot).mean["force"].shape == (12,)


@pytest.mark.parametrize("inputs, outputs, heads, message", [
    (["vision", "proprio"], ["proprio"], {}, r"input modalities \['vision'\] are not in this robot's data"),
    (["proprio"], ["proprio", "flow"], {}, r"output modalities \['flow'\] are not in this robot's data"),
    (["proprio"], ["proprio"], {"contact_weight": 1.0}, "this robot has none"),
])
def test_a_modality_the_robot_lacks_is_refused_naming_it(inputs, outputs, heads, message):
    blind = generic_layout(proprio=6, action=2, force=None, image_size=None, flow=False)
    with pytest.raises(ValueError, match=message):
        PerceptionCVAE(CVAEConfig(inputs, outputs, **TINY_MODEL, heads=Heads(**heads)), blind)


def test_the_data_module_refuses_a_sensor_its_dataset_lacks(tiny_data, tmp_path):
    """A dataset whose layout has no flow: a model that predicts flow is refused by name, before any batch."""
    root = tmp_path / "data"
    root.mkdir()
    for path in tiny_data.iterdir():
        if path.is_file():
            (root / path.name).symlink_to(path)
    manifest = json.loads((tiny_data / "dataset.json").read_text())
    manifest["keys"].pop("flow.npy")
    manifest[MODALITIES_KEY]["flow"] = None
    (root / "dataset.json").unlink()
    (root / "dataset.json").write_text(json.dumps(manifest))
    dm = ShardDataModule(str(root), verify=False)
    assert dm.layout.flow is False and "flow" not in dm.layout.modalities
    dm.keys = ["vision", "proprio", "action", "flow"]
    with pytest.raises(ValueError, match=r"holds no flow.npy .*batch keys \['flow'\] need it"):
        dm.setup("fit")


def test_a_model_given_another_robot_s_data_says_what_differs(tiny_data):
    network = CVAEConfig(["proprio"], ["proprio", "force"], **TINY_MODEL)
    dm = ShardDataModule(str(tiny_data), verify=False)
    with pytest.raises(ValueError, match=r"trained on simulated soft finger, 12 links.*proprio: 15 against 23"):
        PerceptionModule(network, layout=finger_layout(12, 96).to_json(), data=DataSource.of(dm))
    # another camera: not this model's business
    PerceptionModule(network, layout=finger_layout(12, 96).to_json(), data=DataSource(finger_layout(12, 64)))
