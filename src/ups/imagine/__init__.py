"""Proposal generation: the policy / world-model / narrator protocols and the interleaved loop."""
