"""A prompt longer than the model's token limit is a bad request through a real server, never cut."""

from __future__ import annotations

import numpy as np
import pytest
from openpi_client.websocket_client_policy import WebsocketClientPolicy

from innon.serve import ServerConfig, serve_in_thread
from innon.space.layout import DIM


def _obs(prompt: str) -> dict:
    rng = np.random.default_rng(0)
    return {
        "observation/images/head": rng.integers(0, 256, (240, 320, 3), dtype=np.uint8),
        "observation/state": rng.normal(size=DIM).astype(np.float32) * 0.1,
        "prompt": prompt,
        "embodiment": "human",
    }


def test_too_long_prompt_is_a_bad_request_and_the_server_keeps_serving(serve_policy):
    from innon.model import get_config

    limit = get_config("tiny").max_token_len  # the fixture's checkpoint is the tiny config
    long = " ".join(["pick up the purple cylinder"] * limit)  # far more words than tokens allowed
    with serve_in_thread(serve_policy, ServerConfig(port=0, max_message_bytes=8 * 2**20)) as s:
        client = WebsocketClientPolicy("127.0.0.1", s.port)
        with pytest.raises(RuntimeError, match=f"bad request: field 'prompt'.*max_token_len {limit}"):
            client.infer(_obs(long))
        assert client.infer(_obs("pick up the purple cylinder"))["actions"].shape[-1] == DIM
