"""The non-equivariant encoder of the ``CnnPolicy`` students, :class:`PlainCnnExtractor`, now lives with the other
encoders in :mod:`sb3_symvd.common.torch_layers`; it stays importable from here."""

from sb3_symvd.common.torch_layers import PlainCnnExtractor

__all__ = ["PlainCnnExtractor"]
