"""MINERVA as a lerobot policy plugin: ``lerobot-train --policy.type=minerva``.

lerobot 0.4.4 imports every installed distribution whose name starts with ``lerobot_policy_``
(``lerobot.utils.import_utils.register_third_party_plugins``); importing this package registers
``MinervaConfig`` under the type ``"minerva"``. lerobot then finds ``MinervaPolicy`` in
``modeling_minerva`` and ``make_minerva_pre_post_processors`` in ``processor_minerva`` by name.
The model itself is ``minerva_models`` (from the capfloor repository).
"""

from lerobot_policy_minerva.configuration_minerva import MinervaConfig
from lerobot_policy_minerva.modeling_minerva import MinervaPolicy
from lerobot_policy_minerva.processor_minerva import make_minerva_pre_post_processors

__all__ = ["MinervaConfig", "MinervaPolicy", "make_minerva_pre_post_processors"]
