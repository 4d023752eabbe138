"""armnet_rl: sigma-delta spiking Q-networks (ArmNet) for visual arm control.

Importing the package registers the Gymnasium env ``armnet_rl/PanelCentering-v0``.
"""
from gymnasium.envs.registration import register, registry

__version__ = "0.1.0"

if "armnet_rl/PanelCentering-v0" not in registry:
    register(id="armnet_rl/PanelCentering-v0", entry_point="armnet_rl.envs:PanelCenteringEnv")
