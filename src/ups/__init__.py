"""ups: uncertainty-aware policy steering of generative robot policies.

The pipeline (see ``design.md`` in the repository): propose K action plans, imagine and narrate
their outcomes, score the options with a language-model verifier, turn the scores into a
conformal prediction set, and resolve it by executing, clarifying or asking for an intervention.
"""

__version__ = "0.1.0"
