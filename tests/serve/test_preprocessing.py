"""One image preprocessing: the server and the evaluation loader agree bit for bit, and the
model's own float resize (for images handed to it at another size) to within one 8-bit level."""

from __future__ import annotations

import numpy as np
import torch

from innon.datasets.decoding import FrameDecoder
from innon.datasets.loader import LoaderConfig, MixtureDataset
from innon.datasets.mixture import MixtureRecipe, MixtureSource
from innon.serve import parse_request, serve_in_thread
from innon.space.images import canvas_to_model, fit_size, image_to_model
from innon.space.layout import DIM

from ..datasets.conftest_pipeline import write_dataset


def _capture_pixels(model):
    """What the vision tower is fed, call by call (a forward pre-hook on the real model)."""
    seen: list[torch.Tensor] = []
    hook = model.vision_tower.register_forward_pre_hook(
        lambda _m, args, kwargs: seen.append(kwargs["pixel_values"].detach().clone()), with_kwargs=True
    )
    return seen, hook


def test_server_and_evaluation_loader_give_bit_identical_model_inputs(serve_policy, tmp_path):
    from openpi_client.websocket_client_policy import WebsocketClientPolicy

    model = serve_policy.predict.model
    s = model.cfg.vision.image_size  # 32 for tiny: a 7.5x downscale, where resizers differ most
    write_dataset(tmp_path / "data", ((3, 6, "human", "pick up the cup", False),))
    recipe = MixtureRecipe("one", (MixtureSource("data", 1.0),), root=str(tmp_path))
    config = LoaderConfig(action_horizon=4, train=False, normalization="none", image_height=s, image_width=s)
    ds = MixtureDataset(recipe, config)
    frame_index = 4
    loader_input = ds[frame_index]["observation.images.head"]
    # the same stored frame, as a camera/client would send it (240x320 uint8)
    path = ds.sources[0].videos["observation.images.head"][0]
    frame = FrameDecoder().frame(path, frame_index)
    assert frame.shape == (240, 320, 3)

    obs = {
        "observation/images/head": frame,
        "observation/state": np.zeros(DIM, np.float32),
        "prompt": "x",
        "embodiment": "human",
    }
    state, mask = np.zeros(DIM, np.float32), np.ones(DIM, bool)
    batch = serve_policy.predict.batch({"head": frame}, "x", state, mask, "human")
    # the server hands the model the loader's uint8 canvas, which it scales as in training
    assert batch["images"].dtype == torch.uint8
    assert torch.equal(canvas_to_model(batch["images"][0, 0]), loader_input)

    seen, hook = _capture_pixels(model)
    try:
        with serve_in_thread(serve_policy) as server:
            WebsocketClientPolicy("127.0.0.1", server.port).infer(obs)
        # the model's own resize (a full-size frame handed to it): the float resize_with_pad
        with torch.inference_mode():
            model.embed_images(image_to_model(frame, 240, 320)[None, None])
    finally:
        hook.remove()
    assert len(seen) == 2
    assert torch.equal(seen[0][0].float(), loader_input)  # through a real server round trip
    # ... which differs from the 8-bit image_to_model only by its rounding: at most one level
    own = seen[1][0].float()
    assert (own - loader_input).abs().max() <= 2 / 255 + 1e-6
    rh, _ = fit_size(240, 320, s, s)
    top = (s - rh) // 2
    for pad in (own[:, :top], own[:, top + rh :], loader_input[:, :top], loader_input[:, top + rh :]):
        assert (pad == -1).all()  # the same padding bands
    assert serve_policy.infer(parse_request(obs))["actions"].shape == (serve_policy.action_horizon, DIM)
