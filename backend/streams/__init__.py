"""Live streams of poses to other tools: VMC (Blender, Unity, VSeeFace, VNyan) and VRChat OSC trackers.

- :mod:`backend.streams.unity`: imucap's world and segment frames to Unity's left-handed Y-up frame;
- :mod:`backend.streams.humanoid`: imucap segments to Unity ``HumanBodyBones`` (local rotations
  against a T-pose rest, local positions);
- :mod:`backend.streams.vmc` / :mod:`backend.streams.vrchat`: the OSC datagrams of each protocol;
- :mod:`backend.streams.manager`: the running streams (start, stop, counts), fed by the pose hub.

See ``docs/integrations.md`` for how each receiving tool is set up.
"""
