"""The keys data travel under, spelled once (as LeRobot's ``OBS_STATE`` / ``ACTION``).

Two dicts cross stage boundaries:

- a loader **sample** (`innon.datasets.loader`): a LeRobot dataset's features under their
  feature names (``observation.state``, ``action``, ``observation.images.<camera>``, ...) and the
  sample's labels (``task``, ``embodiment``, ``is_human``, ...);
- the model's **batch** (`innon.train.build.ModelCollate` builds it from samples, the server builds
  one per request, `innon.model.Human0` reads it): ``images`` (B, ncam, 3, H, W), ``image_masks``,
  ``tokens`` / ``token_mask``, ``state`` / ``state_mask`` (B, 59), ``actions`` / ``action_mask``
  (B, H, 59), ``is_human`` (B,), and the labels carried along.

A feature name starts with ``OBS_`` or is ``ACTION``; a batch key has the bare name (``STATE``,
``ACTIONS``). ``ACTION_MASK`` is both (the same column name and batch key).
"""

from __future__ import annotations

# -- a LeRobot dataset's features (column and video names), as a loader sample carries them
OBS_STATE = "observation.state"
OBS_STATE_MASK = "observation.state_mask"
ACTION = "action"
ACTION_MASK = "action_mask"
OBS_IMAGES = "observation.images"  # the cameras' prefix: observation.images.<camera>
HEAD_IMAGE = f"{OBS_IMAGES}.head"
KEYPOINTS = "observation.keypoints_2d"

# -- a loader sample's labels (the batch carries the first ones too)
TASK = "task"  # the language instruction
EMBODIMENT = "embodiment"  # "human" or a robot name
EMBODIMENT_ID = "embodiment_id"  # its index in the data's embodiments
IS_HUMAN = "is_human"
INDEX = "index"  # the sample's index in the dataset
ACTION_IS_PAD = "action_is_pad"  # (H,) steps past the episode's end
SOURCE = "source"
SOURCE_ID = "source_id"
EPISODE_INDEX = "episode_index"
FRAME_INDEX = "frame_index"
AUGMENT_WRIST = "augment_wrist"  # which cameras are wrist cameras, for batch augmentation

# -- the model's batch
IMAGES = "images"
IMAGE_MASKS = "image_masks"
IMAGE_IS_WRIST = "image_is_wrist"
TOKENS = "tokens"
TOKEN_MASK = "token_mask"
STATE = "state"
STATE_MASK = "state_mask"
ACTIONS = "actions"
# ACTION_MASK, IS_HUMAN, EMBODIMENT_ID, EMBODIMENT, TASK, INDEX: as above

# what the model reads to sample actions (STATE_MASK is optional)
MODEL_INPUTS = (IMAGES, IMAGE_MASKS, TOKENS, TOKEN_MASK, STATE, STATE_MASK)
