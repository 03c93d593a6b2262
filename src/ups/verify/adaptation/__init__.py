"""Adapting a small local language model into a verifier: data, LoRA training, the adapter.

No capable model can be downloaded on these machines, so the project makes one: SmolLM2-135M
with a LoRA adapter on its top layers, trained on verification prompts generated from a grammar
of instructions (:mod:`.grammar`), with answers derived from the instruction's intents and the
options' outcome keys (:mod:`.examples`). The paper's instruction tables are the evaluation and
are never trained on (:mod:`.guard`). Generic in the task: a task contributes a
:class:`~ups.verify.adaptation.grammar.Phrasebook` and its outcome table.
"""
