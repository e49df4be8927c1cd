"""The perception model: shapes, units, validation, training, failure modes, checkpoints, TensorBoard panels."""

from __future__ import annotations

import math

import lightning.pytorch as L
import pytest
import torch
from lightning.pytorch.loggers import TensorBoardLogger
from torch.utils.data import DataLoader

from vtp.core.modalities import MODALITIES, output_names
from vtp.data.normalization import Statistics, stat_shapes
from vtp.model import PerceptionCVAE, PerceptionModule
from vtp.model.cvae import CVAEConfig
from vtp.model.heads import Heads
from vtp.model.module import DataSource
from vtp.sim.layout import FINGER, FORCE_DIM, IMAGE_SIZE, PROPRIO_DIM
from vtp.training.figures import PredictionFigures

from conftest import TINY_MODEL as TINY
from conftest import assert_matches, fixed_batch, make_batch, reference_metrics

PAPER_CASES = [
    (["proprio"], ["proprio", "force"]),
    (["vision", "proprio"], ["proprio", "force"]),
    (["vision", "proprio"], ["proprio", "force", "flow"]),
]
OUT_SHAPES = {"proprio": (PROPRIO_DIM,), "force": (FORCE_DIM,), "flow": (2, IMAGE_SIZE, IMAGE_SIZE)}


def nontrivial_normalization() -> Statistics:
    g = torch.Generator().manual_seed(7)
    mean = {m: torch.randn(n, generator=g) * 3 for m, n in stat_shapes(FINGER).items()}
    std = {m: 0.5 + torch.rand(n, generator=g) * 2 for m, n in stat_shapes(FINGER).items()}
    return Statistics(FINGER, {m: {"mean": mean[m].tolist(), "std": std[m].tolist()} for m in mean})


class DictBatches(L.LightningDataModule):
    """Test scaffolding: serves fixed lists of dict batches, and exposes `normalization` like the data module."""

    def __init__(self, train, val=None, normalization: Statistics | None = None):
        super().__init__()
        self.train_batches, self.val_batches, self.normalization = train, val or train, normalization

    def train_dataloader(self):
        return DataLoader(self.train_batches, batch_size=None, shuffle=False)

    def val_dataloader(self):
        return DataLoader(self.val_batches, batch_size=None)

    def test_dataloader(self):
        return DataLoader(self.val_batches, batch_size=None)

    def predict_dataloader(self):
        return DataLoader(self.val_batches, batch_size=None)


def trainer(**kwargs) -> L.Trainer:
    defaults = dict(accelerator="cpu", devices=1, logger=False, enable_checkpointing=False, enable_progress_bar=False,
                    enable_model_summary=False, num_sanity_val_steps=0)  # fmt: skip
    return L.Trainer(**(defaults | kwargs))


@pytest.mark.parametrize("inputs,outputs", PAPER_CASES)
def test_shapes_for_the_paper_cases(inputs, outputs):
    module = PerceptionModule(CVAEConfig(inputs, outputs, **TINY), layout=FINGER.to_json()).eval()
    batch = make_batch(outputs, n=5)
    out = module(batch, sample=True)
    assert set(out.predictions) == set(outputs)
    for m in outputs:
        assert out.predictions[m].shape == (5, *OUT_SHAPES[m]) and out.predictions[m].dtype == torch.float32
    for latent in (out.mu, out.logvar, out.z, out.c):
        assert latent.shape == (5, TINY["latent_dim"])
    encoded, conditioned = module.model.latents(batch)
    torch.testing.assert_close(encoded, out.mu)
    with torch.no_grad():
        pred = module.predict_step(batch, 0)
    assert set(pred) == set(output_names(outputs)) | {"episode", "step"}  # the names vtp.Predictor and ONNX give
    for m in outputs:  # images channels-last, as the shards store them
        shape = OUT_SHAPES[m] if len(OUT_SHAPES[m]) == 1 else (*OUT_SHAPES[m][1:], OUT_SHAPES[m][0])
        assert pred[MODALITIES[m].output_name].shape == (5, *shape)


def test_sampling_only_when_asked():
    model = PerceptionCVAE(CVAEConfig(["proprio"], ["force"], **TINY | {"cnn_channels": (8, 8, 16, 16)}), FINGER)
    batch = make_batch(n=4)
    det = model(batch, sample=False)
    torch.testing.assert_close(det.z, det.mu)
    torch.testing.assert_close(model(batch, sample=False).predictions["force"], det.predictions["force"])
    assert not torch.allclose(model(batch, sample=True).z, det.mu)


def test_the_inference_copy_is_the_same_function_with_packed_linear_layers():
    from vtp.model.blocks import PackedLinear, inference_copy

    network = CVAEConfig(["vision", "proprio"], ["proprio", "force"], **TINY | {"cnn_channels": (8, 8, 16, 16)},
                         heads=Heads(contact_weight=1.0))
    model = PerceptionCVAE(network, FINGER)
    copy = inference_copy(model)
    batch = make_batch(n=5)
    with torch.no_grad():
        for field in ("mu", "c", "contact"):
            torch.testing.assert_close(getattr(copy(batch, sample=False), field),
                                       getattr(model(batch, sample=False), field))
    assert not any(isinstance(m, torch.nn.Linear) for m in copy.modules())
    assert any(isinstance(m, PackedLinear) for m in copy.encoders["vision"].modules())  # the CNN's head too
    assert not list(copy.parameters()) or not any(p.requires_grad for p in copy.parameters())
    assert isinstance(model.fusion[0], torch.nn.Linear) and model.training  # the original is left as it was


def test_predict_step_is_in_physical_units():
    inputs, outputs = PAPER_CASES[2]
    norm = nontrivial_normalization()
    module = PerceptionModule(CVAEConfig(inputs, outputs, **TINY), layout=FINGER.to_json()).eval()
    module.set_normalization(norm)
    batch = make_batch(outputs, n=4)
    with torch.no_grad():
        standardised = module(batch).predictions
        physical = module.predict_step(batch, 0)
    for m in outputs:
        expected = standardised[m] * norm.std[m].view(-1, *([1] * (standardised[m].dim() - 2))) + norm.mean[m].view(
            -1, *([1] * (standardised[m].dim() - 2))
        )
        got = physical[MODALITIES[m].output_name]
        got = got.permute(0, 3, 1, 2) if got.dim() == 4 else got  # flow comes channels-last
        torch.testing.assert_close(got, expected)
        assert not torch.allclose(got, standardised[m])


def test_validation_metrics_are_physical_rmse_with_persistence_baseline():
    inputs, outputs = PAPER_CASES[2]
    norm = nontrivial_normalization()
    batches = [make_batch(outputs, n=6, seed=s) for s in range(2)]
    module = PerceptionModule(CVAEConfig(inputs, outputs, **TINY), data=DataSource(FINGER, norm))
    metrics = trainer().validate(module, datamodule=DictBatches(batches, normalization=norm), verbose=False)[0]
    torch.testing.assert_close(module.stats.std_force, norm.std["force"])  # the data's statistics, held

    def rmse(pairs):
        return math.sqrt(sum(float(((p - t) ** 2).sum()) for p, t in pairs) / sum(t.numel() for _, t in pairs))

    module.eval()
    with torch.no_grad():
        preds = [module(b).predictions for b in batches]
    force = [(norm.destandardize("force", p["force"]), norm.destandardize("force", b["next_force"]))
             for p, b in zip(preds, batches)]
    assert metrics["val/rmse_force"] == pytest.approx(rmse(force), rel=1e-4)
    persistence = [(norm.destandardize("proprio", b["proprio"]), norm.destandardize("proprio", b["next_proprio"]))
                   for b in batches]
    assert metrics["val/baseline_rmse_proprio"] == pytest.approx(rmse(persistence), rel=1e-4)
    still = [(torch.zeros_like(b["flow"]), norm.destandardize("flow", b["flow"])) for b in batches]
    assert metrics["val/baseline_rmse_flow"] == pytest.approx(rmse(still), rel=1e-4)
    for key in ("val/loss", "val/kl", "val/recon_proprio", "val/recon_force", "val/recon_flow", "hp/val_rmse_force"):
        assert key in metrics
    assert len(module.per_channel_rmse["val"]["force"]) == FORCE_DIM
    assert len(module.per_channel_rmse["val"]["proprio"]) == PROPRIO_DIM
    assert metrics["val/rmse_force/link07"] == pytest.approx(module.per_channel_rmse["val"]["force"][7])
    per_link = torch.cat([(p - t) for p, t in force])[:, 7]
    assert module.per_channel_rmse["val"]["force"][7] == pytest.approx(float(per_link.square().mean().sqrt()), rel=1e-4)


def test_the_data_s_statistics_are_held_as_buffers_not_hyperparameters():
    norm = nontrivial_normalization()
    module = PerceptionModule(CVAEConfig(["proprio"], ["force"], **TINY), data=DataSource(FINGER, norm, where="data/x"))
    torch.testing.assert_close(module.stats.std_force, norm.std["force"])
    assert "data" not in module.hparams and module.hparams.layout == FINGER.to_json()
    assert module.hparams.network == CVAEConfig(["proprio"], ["force"], **TINY).to_dict()


def test_metric_objects_are_separate_per_stage():
    module = PerceptionModule(CVAEConfig(["proprio"], ["proprio", "force"], **TINY), layout=FINGER.to_json())
    objects = ([module.metrics.rmse[s]["force"] for s in ("train", "val", "test")]
               + [module.metrics.baseline_rmse[s]["force"] for s in ("val", "test")])
    assert len({id(o) for o in objects}) == len(objects)
    registered = {id(m) for m in module.modules()}
    assert all(id(o) in registered for o in objects)  # moved to the device with the module


@pytest.mark.parametrize(
    "kwargs,name",
    [
        (dict(inputs=["touch"], outputs=["force"]), "touch"),
        (dict(inputs=["proprio"], outputs=["vision"]), "vision"),  # vision is an input only
        (dict(inputs=[], outputs=["force"]), "input"),
        (dict(inputs=["proprio"], outputs=[]), "output"),
        (dict(inputs="proprio", outputs=["force"]), "string"),
    ],
)
def test_bad_modalities_raise_value_error_naming_them(kwargs, name):
    with pytest.raises(ValueError, match=name) as info:
        PerceptionModule(CVAEConfig(**kwargs, **TINY), layout=FINGER.to_json())
    assert "proprio" in str(info.value)  # lists the allowed ones


def test_bad_loss_weights_raise():
    with pytest.raises(ValueError, match="flow"):
        PerceptionModule(CVAEConfig(["proprio"], ["force"], **TINY), loss_weights={"flow": 2.0},
                         layout=FINGER.to_json())


def test_logvar_is_bounded():
    model = PerceptionCVAE(CVAEConfig(["proprio"], ["force"], latent_dim=8, code_dim=8, hidden_dim=16, depth=1,
                                      logvar_min=-6.0, logvar_max=2.0), FINGER)
    bounded = model.bound_logvar(torch.linspace(-1e4, 1e4, 1001))
    assert bounded.min() >= -6.0 and bounded.max() <= 2.0
    assert (bounded.diff() >= 0).all()
    with torch.no_grad():
        for p in model.parameters():
            p.mul_(100.0)
        _, logvar = model.encode({"proprio": 100 * torch.randn(16, PROPRIO_DIM)})
    assert logvar.min() >= -6.0 and logvar.max() <= 2.0


def test_beta_warmup_is_linear_from_zero():
    module = PerceptionModule(CVAEConfig(["proprio"], ["force"], **TINY), beta=0.5, kl_warmup_steps=10,
                              layout=FINGER.to_json())
    assert [module.beta_at(s) for s in (0, 5, 10, 50)] == [0.0, 0.25, 0.5, 0.5]
    assert PerceptionModule(CVAEConfig(["proprio"], ["force"], **TINY), beta=0.5, kl_warmup_steps=0,
                            layout=FINGER.to_json()).beta_at(0) == 0.5


def test_free_bits_floor_the_kl_term():
    batch = make_batch(n=8)
    plain = PerceptionModule(CVAEConfig(["proprio"], ["force"], **TINY), beta=1.0, layout=FINGER.to_json())
    floored = PerceptionModule(CVAEConfig(["proprio"], ["force"], **TINY), beta=1.0, free_bits=5.0,
                               layout=FINGER.to_json())
    floored.load_state_dict(plain.state_dict())
    with torch.no_grad():
        loss, terms, _ = plain.compute_loss(batch, "val")
        loss_fb, terms_fb, _ = floored.compute_loss(batch, "val")
    torch.testing.assert_close(terms["kl"], terms_fb["kl"])  # the logged KL is the true one
    assert float(loss_fb - terms_fb["recon_force"]) >= 5.0 * TINY["latent_dim"] - 1e-4
    torch.testing.assert_close(loss, terms["recon_force"] + terms["kl"])


def test_tiny_model_overfits_fixed_batches():
    torch.manual_seed(0)
    batches = [make_batch(("proprio", "force"), n=16, seed=s) for s in range(4)]
    module = PerceptionModule(CVAEConfig(["proprio"], ["proprio", "force"], latent_dim=32, code_dim=64, hidden_dim=128,
                                         depth=1), lr=3e-3, beta=1e-4, kl_warmup_steps=20,
                              layout=FINGER.to_json())  # fmt: skip

    def mean_loss() -> float:  # deterministic: the mean latent, full beta
        module.eval()
        with torch.no_grad():
            loss = sum(float(module.compute_loss(b, "val")[0]) for b in batches) / len(batches)
        module.train()
        return loss

    start = mean_loss()
    trainer(max_steps=100, limit_val_batches=0).fit(module, datamodule=DictBatches(batches))
    assert module.global_step == 100
    assert mean_loss() < 0.3 * start


@pytest.mark.parametrize("stage", ["train", "val"])
def test_nan_loss_raises_naming_stage_step_and_term(stage):
    good = make_batch(("proprio", "force"), n=4)
    bad = dict(good, next_force=torch.full_like(good["next_force"], float("nan")))
    module = PerceptionModule(CVAEConfig(["proprio"], ["proprio", "force"], **TINY), layout=FINGER.to_json())
    data = DictBatches([bad] if stage == "train" else [good], val=[bad])
    with pytest.raises(FloatingPointError, match=rf"in {stage} at global step \d+: .*recon_force=nan.*next_force"):
        trainer(max_steps=2).fit(module, datamodule=data)


def test_checkpoint_roundtrip_keeps_predictions_and_statistics(tmp_path):
    inputs, outputs = PAPER_CASES[1]
    norm = nontrivial_normalization()
    batches = [make_batch(outputs, n=4, seed=s) for s in range(2)]
    data = DictBatches(batches, normalization=norm)
    module = PerceptionModule(CVAEConfig(inputs, outputs, **TINY), data=DataSource(FINGER, norm))
    fit = trainer(max_steps=3, limit_val_batches=0)
    fit.fit(module, datamodule=data)
    path = tmp_path / "model.ckpt"
    fit.save_checkpoint(path)

    reloaded = PerceptionModule.load_from_checkpoint(path).eval()
    module.eval()
    assert reloaded.inputs == inputs and reloaded.outputs == outputs
    for m in stat_shapes(FINGER):
        torch.testing.assert_close(getattr(reloaded.stats, f"mean_{m}"), norm.mean[m])
        torch.testing.assert_close(reloaded.normalization().std[m], norm.std[m])
    with torch.no_grad():
        for b in batches:
            expected, got = module.predict_step(b, 0), reloaded.predict_step(b, 0)
            for k in expected:
                torch.testing.assert_close(got[k], expected[k])
    predicted = trainer().predict(reloaded, datamodule=DictBatches(batches))  # no statistics: the checkpoint's are kept
    expected_force = module.predict_step(batches[0], 0)["next_force"].detach()
    torch.testing.assert_close(predicted[0]["next_force"], expected_force)
    assert not torch.allclose(expected_force, module(batches[0]).predictions["force"].detach())


def test_tensorboard_gets_scalars_hparams_and_figures(tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    inputs, outputs = PAPER_CASES[2]
    batches = [make_batch(outputs, n=4, seed=s) for s in range(2)]
    logger = TensorBoardLogger(tmp_path, name="tb", default_hp_metric=False)
    norm = nontrivial_normalization()
    module = PerceptionModule(CVAEConfig(inputs, outputs, **TINY), data=DataSource(FINGER, norm))
    trainer(max_steps=2, logger=logger, num_sanity_val_steps=1, log_every_n_steps=1,
            callbacks=[PredictionFigures(n_samples=2)]).fit(module, datamodule=DictBatches(batches, normalization=norm))
    events = list((tmp_path / "tb").rglob("events.out.tfevents.*"))
    assert events
    tags = {"images": set(), "scalars": set()}
    for event_file in events:
        acc = EventAccumulator(str(event_file), size_guidance={"images": 0, "scalars": 0}).Reload()
        for kind in tags:
            tags[kind] |= set(acc.Tags()[kind])
    assert {"val/figure_flow", "val/figure_force"} <= tags["images"]
    expected = {"train/loss", "train/beta", "train/kl", "val/rmse_flow", "val/baseline_rmse_force",
                "val/rmse_force/link07", "val/rmse_proprio/q3", "hp/val_rmse_force", "hp/val_rmse_flow",
                "val/contact_f1", "val/n_onset"}  # fmt: skip
    assert expected <= tags["scalars"]


def contact_batches(partner: bool, sizes=(13, 9, 11), seed: int = 3) -> tuple[list[dict], Statistics]:
    """Standardised batches with sparse non-negative forces (every contact regime present), and their statistics."""
    b = fixed_batch(sum(sizes), seed)
    norm = Statistics.identity(FINGER)
    norm.std["force"] = torch.full((FORCE_DIM,), 0.7)  # zero-centred, one scale: as the data's force statistics
    batches, start = [], 0
    for i, n in enumerate(sizes):
        batch = make_batch(("proprio", "force"), n=n, seed=i)
        part = slice(start, start + n)
        keys = ("force", "next_force") + (("object_force", "next_object_force") if partner else ())
        batch.update({k: norm.standardize("force", torch.from_numpy(b[k][part])) for k in keys})
        batches.append(batch)
        start += n
    return batches, norm


@pytest.mark.parametrize("partner", [True, False])
def test_contact_metrics_of_val_and_test_equal_the_numpy_reference(partner):
    batches, norm = contact_batches(partner)
    module = PerceptionModule(CVAEConfig(["proprio"], ["proprio", "force"], **TINY), data=DataSource(FINGER, norm))
    data = DictBatches(batches, normalization=norm)
    val = trainer().validate(module, datamodule=data, verbose=False)[0]
    test = trainer().test(module, datamodule=data, verbose=False)[0]
    module.eval()
    with torch.no_grad():
        pred = torch.cat([norm.destandardize("force", module(b).predictions["force"]) for b in batches]).numpy()
    keys = ("force", "next_force") + (("object_force", "next_object_force") if partner else ())
    truth = {k: torch.cat([norm.destandardize("force", b[k]) for b in batches]).numpy() for k in keys}
    reference = reference_metrics(pred, **truth)
    assert ("force_rmse_object_onset" in reference) == partner and "contact_auroc_onset" in reference
    for stage, metrics in (("val", val), ("test", test)):
        assert_matches({k.removeprefix(f"{stage}/"): v for k, v in metrics.items()
                        if k.removeprefix(f"{stage}/") in reference}, reference)
        assert not any(k.startswith(f"{stage}/force_rmse_object") for k in metrics) or partner


def test_contact_head_learns_each_links_contact_and_the_contact_metrics_score_its_probabilities():
    """With contact_weight the model also classifies each link's contact at t+1: its BCE falls in training, and
    val's contact metrics rank by the head's max link probability, not by the predicted force."""
    torch.manual_seed(0)
    batches, norm = contact_batches(partner=True, sizes=(16, 16, 16, 16))
    for b in batches:  # contact at t+1 a function of the inputs: links 0-2 where their proprio is high
        touching = torch.zeros(len(b["proprio"]), FORCE_DIM, dtype=torch.bool)
        touching[:, :3] = b["proprio"][:, :3] > 1.0
        b["next_force"] = norm.standardize("force", touching.float() * 0.5)
    module = PerceptionModule(CVAEConfig(["proprio"], ["proprio", "force"], **TINY, heads=Heads(contact_weight=1.0)),
                              lr=3e-3, data=DataSource(FINGER, norm))
    assert PerceptionModule(CVAEConfig(["proprio"], ["proprio", "force"], **TINY),
                            layout=FINGER.to_json()).model.contact_head is None

    def bce() -> float:
        module.eval()
        with torch.no_grad():
            return sum(float(module.compute_loss(b, "val")[1]["contact_bce"]) for b in batches) / len(batches)

    start = bce()
    data = DictBatches(batches, normalization=norm)
    trainer(max_steps=300, limit_val_batches=0).fit(module, datamodule=data)
    assert bce() < 0.4 * start
    val = trainer().validate(module, datamodule=data, verbose=False)[0]
    module.eval()
    with torch.no_grad():
        outs = [module(b) for b in batches]
    probability = torch.cat([torch.sigmoid(o.contact) for o in outs]).numpy()
    pred = torch.cat([norm.destandardize("force", o.predictions["force"]) for o in outs]).numpy()
    truth = {k: torch.cat([norm.destandardize("force", b[k]) for b in batches]).numpy()
             for k in ("force", "next_force", "object_force", "next_object_force")}
    reference = reference_metrics(pred, **truth, score=probability.max(1), predicted=(probability > 0.5).any(1))
    assert_matches({k.removeprefix("val/"): v for k, v in val.items() if k.removeprefix("val/") in reference},
                   reference)
    assert val["val/contact_auroc"] > 0.9
    assert module.predict_step(batches[0], 0)["next_contact"].shape == (16, FORCE_DIM)


def test_contact_head_needs_the_force_output():
    with pytest.raises(ValueError, match="contact_weight"):
        PerceptionModule(CVAEConfig(["proprio"], ["proprio"], **TINY, heads=Heads(contact_weight=1.0)),
                         layout=FINGER.to_json())
    with pytest.raises(ValueError, match="contact_weight"):
        PerceptionModule(CVAEConfig(["proprio"], ["proprio", "force"], **TINY, heads=Heads(contact_weight=-1.0)),
                         layout=FINGER.to_json())


def test_variance_head_learns_where_the_force_is_noisy_and_leaves_the_model_as_it_is():
    """With variance_weight the model also predicts the log-variance of each link's next-force error: its NLL
    leaves every other parameter's gradient at zero, and it learns that the force is noisier where it is."""
    torch.manual_seed(0)
    batches = [make_batch(("proprio", "force"), n=64, seed=s) for s in range(4)]
    for b in batches:  # noise of std 1 where proprio[0] > 0, 0.1 elsewhere
        scale = torch.where(b["proprio"][:, :1] > 0, 1.0, 0.1)
        b["next_force"] = b["next_force"] + scale * torch.randn_like(b["next_force"])
    module = PerceptionModule(CVAEConfig(["proprio"], ["proprio", "force"], **TINY, heads=Heads(variance_weight=1.0)),
                              lr=3e-3, layout=FINGER.to_json())
    assert PerceptionModule(CVAEConfig(["proprio"], ["proprio", "force"], **TINY),
                            layout=FINGER.to_json()).model.variance_head is None

    loss, terms, _ = module.compute_loss(batches[0], "val")
    terms["force_nll"].backward()
    head = {id(p) for p in module.model.variance_head.parameters()}
    assert all(p.grad is None or not p.grad.any() for p in module.parameters() if id(p) not in head)
    assert any(p.grad is not None and p.grad.any() for p in module.model.variance_head.parameters())
    module.zero_grad()

    data = DictBatches(batches, normalization=Statistics.identity(FINGER))
    trainer(max_steps=400, limit_val_batches=0).fit(module, datamodule=data)
    module.eval()
    with torch.no_grad():
        out = [(module(b).force_logvar, b["proprio"][:, 0] > 0) for b in batches]
    logvar, noisy = torch.cat([o[0] for o in out]), torch.cat([o[1] for o in out])
    assert logvar[noisy].mean() > logvar[~noisy].mean() + 0.5  # the mean's own misfit is in both
    val = trainer().validate(module, datamodule=data, verbose=False)[0]
    assert 0.3 < val["val/force_error_z2"] < 3.0  # about calibrated
    std = module.predict_step(batches[0], 0)["next_force_std"]
    assert std.shape == (64, FORCE_DIM) and (std > 0).all()


def test_variance_head_needs_the_force_output():
    with pytest.raises(ValueError, match="variance_weight"):
        PerceptionModule(CVAEConfig(["proprio"], ["proprio"], **TINY, heads=Heads(variance_weight=1.0)),
                         layout=FINGER.to_json())
    with pytest.raises(ValueError, match="variance_weight"):
        PerceptionModule(CVAEConfig(["proprio"], ["proprio", "force"], **TINY, heads=Heads(variance_weight=-1.0)),
                         layout=FINGER.to_json())


def test_the_next_distance_head_learns_from_the_steps_that_have_a_next_one():
    """Its loss is the MSE over the known targets: a NaN target (an episode's last step) adds nothing, and a
    negative weight is refused."""
    module = PerceptionModule(CVAEConfig(["proprio"], ["proprio", "force"], **TINY,
                                         heads=Heads(next_distance_weight=1.0)), layout=FINGER.to_json())
    assert module.extra_batch_keys == ["next_object_distance"]
    g = torch.Generator().manual_seed(0)
    sizes = (("proprio", 23), ("next_proprio", 23), ("force", 20), ("next_force", 20), ("action", 3),
             ("next_object_distance", 20))
    batch = {k: torch.randn(8, d, generator=g) for k, d in sizes}
    _, terms, out = module.compute_loss(batch, "val")
    known = batch["next_object_distance"].clone()
    batch["next_object_distance"][:3] = float("nan")
    _, masked, _ = module.compute_loss(batch, "val")
    expected = (out.next_distance[3:] - known[3:]).square().mean()
    torch.testing.assert_close(masked["next_distance_mse"], expected)
    assert not torch.isclose(terms["next_distance_mse"], expected)
    with pytest.raises(ValueError, match="next_distance_weight"):
        PerceptionModule(CVAEConfig(["proprio"], ["proprio", "force"], **TINY, heads=Heads(next_distance_weight=-1.0)),
                         layout=FINGER.to_json())
