#!/usr/bin/env python3
"""Adds reference outputs to a model card, for the Rust detector's integration test.

For a few images of data-sample/ it preprocesses like the training script (Pillow decode,
convert to RGB or L, bilinear resize to the input size, /255, Z-normalisation), runs the
exported ONNX model with the onnxruntime Python package (no PyTorch needed), and writes the
softmax probabilities (of logits / T, T the card's calibration temperature, 1 without one)
into the card as `reference_outputs`. The Rust test classifies the same
files with its own preprocessing (fast_image_resize) and must agree within a small tolerance.

Usage: training/.venv/bin/python training/reference.py fire sar fire_cnn sar_cnn
"""

import json
import sys
from pathlib import Path

import numpy as np
import onnxruntime as ort
from PIL import Image

REPO = Path(__file__).resolve().parent.parent


def main():
    for name in sys.argv[1:]:
        card_path = REPO / "models" / f"{name}.json"
        card = json.loads(card_path.read_text())
        inp = card["input"]
        ds = card["data"]["datasets"][0]  # data-sample/<first training data set>
        sess = ort.InferenceSession(str(REPO / "models" / f"{name}.onnx"))
        refs = []
        for cls in card["classes"]:
            files = sorted((REPO / "data-sample" / ds / cls).glob("*.jpg"))[:2]
            for f in files:
                im = Image.open(f).convert("RGB" if inp["channels"] == 3 else "L")
                im = im.resize((inp["width"], inp["height"]), Image.BILINEAR)
                a = np.asarray(im, dtype=np.float32) * inp["scale"]
                a = a[None] if inp["channels"] == 1 else a.transpose(2, 0, 1)
                a = (a - np.array(inp["mean"], np.float32)[:, None, None]) / np.array(inp["std"], np.float32)[:, None, None]
                logits = sess.run(None, {inp["name"]: a[None].astype(np.float32)})[0][0]
                logits = logits / card.get("calibration", {}).get("temperature", 1.0)
                p = np.exp(logits - logits.max())
                p /= p.sum()
                refs.append(dict(file=str(f.relative_to(REPO)), class_name=cls, probabilities=[round(float(x), 6) for x in p]))
        card["reference_outputs"] = refs
        card_path.write_text(json.dumps(card, indent=2) + "\n")
        print(f"{name}: {len(refs)} reference outputs")


if __name__ == "__main__":
    main()
