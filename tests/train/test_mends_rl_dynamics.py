"""The gated decoder's sparse training path needs the target's current ids, which only an encoder that
reads the target has: a model whose target is not among its inputs trains on the dense path."""
from __future__ import annotations

import torch

from ldd_train.evaluation import batch_terms
from ldd_train.models import DynamicsModel, FieldInfo
from ldd_train.objectives.dynamics import dynamics_terms


def test_a_target_the_encoder_does_not_read_is_scored_densely():
    torch.manual_seed(0)
    fields = {"tty_chars": FieldInfo("grid", "uint8", (24, 80), classes=256),
              "glyphs": FieldInfo("grid", "uint8", (24, 80), classes=256)}
    reads = DynamicsModel("nethack", fields, "tty_chars", {"hidden": 16, "channels": 4}, {"hidden": 8})
    assert reads.scores_sparsely                            # gate, depth 1, the target is read
    model = DynamicsModel("nethack", fields, "glyphs", {"hidden": 16, "channels": 4}, {"hidden": 8})
    assert type(model.dynamics).__name__ == "GatedCellDecoder" and "glyphs" not in model.inputs
    assert not model.scores_sparsely
    B, T = 2, 2
    batch = {n: torch.randint(30, 60, (B, T + 1, 24, 80)).to(torch.uint8) for n in fields}
    batch["mask"] = torch.ones(B, T + 1, dtype=torch.bool)
    batch["done"] = torch.zeros(B, T + 1, dtype=torch.bool)
    model.train()   # training is where batch_terms asks scores_sparsely (it failed on a shape mismatch)
    terms = batch_terms(model, batch, "glyphs", model.inputs, 0, None, "cpu")
    logits, _ = model({"tty_chars": batch["tty_chars"][:, :-1]})
    dense = dynamics_terms(logits, batch["glyphs"][:, 1:], batch["glyphs"][:, :-1],
                           torch.ones(B, T, dtype=torch.bool))
    assert torch.isfinite(terms["loss"]) and terms["loss"].requires_grad
    torch.testing.assert_close(terms["loss"], dense["loss"])
    assert float(terms["cells"]) == B * T * 24 * 80
