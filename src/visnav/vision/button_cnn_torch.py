"""The convolutional button detector's network, loss and ONNX export (needs ``pip install visnav[train]``).

Imported only by the training path (``visnav train-buttons --method cnn``); detection runs the exported
ONNX file with OpenCV (:class:`visnav.vision.button_cnn.CnnButtonDetector`), so no test or runtime path
imports this module.

**Network** (:class:`ButtonNet`): plain 3 x 3 convolutions with batch normalisation and ReLU, five stride-2
stages (widths ``widths``, two convolutions a stage from stride 4 on), a top-down path (1 x 1 lateral
convolutions, nearest upsampling, addition; Lin et al., feature pyramid networks, 2017) back to stride 4,
and a head (a 3 x 3 convolution and a 1 x 1 one) with five outputs: the centre logit and the raw box sides
(:func:`visnav.vision.button_cnn.decode_outputs`). The input is BGR in [0, 1]; the network standardises it.

**Loss** (:func:`ttf_loss`, TTFNet, Liu et al. 2020): the penalty-reduced focal loss on the centre heat map
(CornerNet / CenterNet: ``-(1 - p)^2 log p`` at centre cells, ``-(1 - y)^4 p^2 log(1 - p)`` elsewhere,
divided by the number of boxes) plus ``giou_weight`` times the weighted GIoU loss of the regressed boxes
(Rezatofighi et al. 2019; TTFNet eq. 3, the weights of :func:`visnav.vision.button_cnn.encode_targets`).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from visnav.vision.button_cnn import _RAW_CLIP, METADATA_KEY

__all__ = ["ButtonNet", "export_onnx", "predict_maps", "save_state", "ttf_loss"]


def _cbr(c_in: int, c_out: int, stride: int = 1) -> list[nn.Module]:
    return [nn.Conv2d(c_in, c_out, 3, stride, 1, bias=False), nn.BatchNorm2d(c_out), nn.ReLU(inplace=True)]


class ButtonNet(nn.Module):
    """The detector network (module docstring); output (N, 5, H / 4, W / 4) for input (N, 3, H, W)."""

    def __init__(self, widths: tuple[int, ...] = (16, 32, 48, 64, 80)) -> None:
        super().__init__()
        c = widths
        self.stem = nn.Sequential(*_cbr(3, c[0], 2))
        self.stages = nn.ModuleList(
            nn.Sequential(*_cbr(c[k - 1], c[k], 2), *_cbr(c[k], c[k])) for k in range(1, len(c))
        )
        self.laterals = nn.ModuleList(nn.Conv2d(c[k + 1], c[k], 1) for k in range(1, len(c) - 1))
        self.head = nn.Sequential(*_cbr(c[1], c[1]), nn.Conv2d(c[1], 5, 1))
        with torch.no_grad():
            self.head[-1].bias.copy_(torch.tensor([-4.6, 1.0, 1.0, 1.0, 1.0]))
            self.head[-1].weight.mul_(0.1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.stem((x - 0.45) / 0.25)
        feats = []
        for stage in self.stages:
            x = stage(x)
            feats.append(x)
        y = feats[-1]
        for k in range(len(feats) - 2, -1, -1):
            y = feats[k] + F.interpolate(self.laterals[k](y), scale_factor=2.0, mode="nearest")
        return self.head(y)


def _giou(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """GIoU of box rows (M, 4) ``(x0, y0, x1, y1)``."""
    iw = (torch.minimum(a[:, 2], b[:, 2]) - torch.maximum(a[:, 0], b[:, 0])).clamp(min=0)
    ih = (torch.minimum(a[:, 3], b[:, 3]) - torch.maximum(a[:, 1], b[:, 1])).clamp(min=0)
    inter = iw * ih
    area_a = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1])
    area_b = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    union = area_a + area_b - inter
    cw = torch.maximum(a[:, 2], b[:, 2]) - torch.minimum(a[:, 0], b[:, 0])
    ch = torch.maximum(a[:, 3], b[:, 3]) - torch.minimum(a[:, 1], b[:, 1])
    hull = cw * ch
    return inter / union.clamp(min=1e-6) - (hull - union) / hull.clamp(min=1e-6)


def ttf_loss(
    out: torch.Tensor,
    heat: torch.Tensor,
    boxes: torch.Tensor,
    weight: torch.Tensor,
    *,
    stride: int = 4,
    giou_weight: float = 5.0,
) -> tuple[torch.Tensor, dict[str, float]]:
    """The TTFNet loss (module docstring) of outputs (N, 5, h, w) and targets of :class:`Batch` shapes."""
    logit = out[:, :1]
    pos = heat >= 1.0
    logp, log1mp = F.logsigmoid(logit), F.logsigmoid(-logit)
    p = torch.sigmoid(logit)
    pos_loss = -(((1 - p) ** 2) * logp)[pos].sum()
    neg_loss = -(((1 - heat) ** 4) * p**2 * log1mp)[~pos].sum()
    n_pos = pos.sum().clamp(min=1)
    focal = (pos_loss + neg_loss) / n_pos
    n, _, h, w = out.shape
    cols = (torch.arange(w, dtype=out.dtype) + 0.5) * stride
    rows = (torch.arange(h, dtype=out.dtype) + 0.5) * stride
    sel = weight[:, 0] > 0
    if sel.any():
        d = stride * torch.exp(out[:, 1:].clamp(*_RAW_CLIP))
        x = cols.view(1, 1, w).expand(n, h, w)[sel]
        y = rows.view(1, h, 1).expand(n, h, w)[sel]
        dd = d.permute(0, 2, 3, 1)[sel]
        pred = torch.stack([x - dd[:, 0], y - dd[:, 1], x + dd[:, 2], y + dd[:, 3]], dim=1)
        target = boxes.permute(0, 2, 3, 1)[sel]
        wsel = weight[:, 0][sel]
        giou = ((1 - _giou(pred, target)) * wsel).sum() / wsel.sum().clamp(min=1e-6)
    else:
        giou = out.sum() * 0.0
    total = focal + giou_weight * giou
    return total, {"focal": float(focal.detach()), "giou": float(giou.detach())}


def predict_maps(net: nn.Module, images: np.ndarray, batch: int = 8) -> np.ndarray:
    """Network outputs (N, 5, h, w) of BGR work images (N, H, W, 3) uint8, in evaluation mode."""
    net.eval()
    outs = []
    with torch.no_grad():
        for k in range(0, images.shape[0], batch):
            x = torch.from_numpy(images[k : k + batch].transpose(0, 3, 1, 2).astype(np.float32) / 255.0)
            outs.append(net(x).numpy())
    return np.concatenate(outs) if outs else np.empty((0, 5, 0, 0), np.float32)


def export_onnx(net: nn.Module, path: str | Path, work_px: int, metadata: dict[str, Any]) -> Path:
    """Write ``net`` as ONNX (opset 13, batch norm folded) with ``metadata`` and the attribution in
    ``metadata_props``; the file is written atomically."""
    import io

    import onnx

    from visnav.io import atomic_write_bytes

    net.eval()
    buf = io.BytesIO()
    torch.onnx.export(
        net,
        (torch.zeros(1, 3, work_px, work_px),),
        buf,
        dynamo=False,
        opset_version=13,
        input_names=["image"],
        output_names=["maps"],
        do_constant_folding=True,
    )
    model = onnx.load_from_string(buf.getvalue())
    del model.metadata_props[:]
    attribution = str(metadata.get("attribution", "not recorded"))
    for key, value in (("attribution", attribution), (METADATA_KEY, json.dumps(metadata, sort_keys=True))):
        entry = model.metadata_props.add()
        entry.key, entry.value = key, value
    model.producer_name = "visnav train-buttons --method cnn"
    model.doc_string = f"visnav button detector; trained on {attribution}"
    return atomic_write_bytes(path, model.SerializeToString())


def save_state(net: nn.Module, path: str | Path) -> Path:
    """Write the PyTorch weights (``state_dict``, batch norm unfolded) atomically, for further training."""
    import io

    from visnav.io import atomic_write_bytes

    buf = io.BytesIO()
    torch.save(net.state_dict(), buf)
    return atomic_write_bytes(path, buf.getvalue())
