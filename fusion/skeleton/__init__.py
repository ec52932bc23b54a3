"""The skeleton: segments, body and hand models, node map, kinematics, joint angles, root motion."""
