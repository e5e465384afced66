"""Policies: features (heightmap, target mask, visual states V), primitives (push-target,
push-obstacle, slide), networks, the modular agent, baselines, training, policy bundles.

Kept import-light on purpose: import the submodule you need, e.g.
``from policies.features import FeatureSpec, observe`` or
``from policies.primitives import push_target``. Nothing heavy (torch, mujoco) is imported here.
"""
