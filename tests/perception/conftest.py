"""Session fixtures of the rendered perception scenes (see perception_scene.py)."""

import pytest
from perception_scene import Frame, Scene, leave_sequence, moving_sequence


@pytest.fixture(scope="session")
def scene() -> Scene:
    return Scene()


@pytest.fixture(scope="session")
def moving_frames(scene) -> list[Frame]:
    return moving_sequence(scene)


@pytest.fixture(scope="session")
def leave_frames(scene) -> list[Frame]:
    return leave_sequence(scene)
