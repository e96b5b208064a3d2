"""TorchRL environments (installed as ``eyerl.envs``)."""
