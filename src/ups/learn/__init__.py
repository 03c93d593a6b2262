"""Learning from interventions (the paper's Section IV-C and Appendix D).

A human intervention records, per step, the observation, the action the base policy would have
taken and the human's action. From such records this package trains a residual policy (the
correction ``a_human - a_base``) and a gate (when a correction is needed), combines them with
the frozen base policy, mixes the combined policy's samples with the base policy's in the
proposals, and measures the human effort the data cost. The DAgger baselines collect the same
kind of records with other rules for when the human takes over.
"""
