"""DrQ-fD: image SAC with random-shift (and optional SO(2)) augmentation and behaviour cloning on demonstrations."""

from sb3_symvd.common.torch_layers import DrQEncoder
from sb3_symvd.drqfd.drqfd import DrQfD
from sb3_symvd.drqfd.policies import DrQCnnPolicy

__all__ = ["DrQCnnPolicy", "DrQEncoder", "DrQfD"]
