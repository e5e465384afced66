"""Training of the modular agent on the twin (paper, Section III and Appendix A).

Stages, each resumable from its own folder under the work directory:

- ``data``          random push-target episodes in fingertip mode: visual states V of both
                    primitives, the full state, rewards (one collection feeds the autoencoder,
                    the DDPG replay preload and the push-obstacle labels)
- ``ae``            the autoencoder on V with rotation augmentation; latent standardisers
- ``push_target``   DDPG with the asymmetric critic (full state), or the symmetric ablation
- ``push_obstacle`` supervised regression of the scripted push-obstacle angle
- ``high_level``    SplitDQN over the trained primitives
- ``evaluate``      the success-rate loop used when ``tso-app eval`` is not available

This package imports hardware and torch, never tso_app: the command passes a FeatureSpec and
a Twin in.
"""
