"""The language-model verifier: backends, response cache, prompts, parsing, score functions.

A score function turns one :class:`ups.types.Query` (an instruction and its lettered options,
"none of the above" last) into a probability vector over the options. Every language-model call
it makes goes through a backend (``local:smollm2``, ``openai:<base_url>#<model>``,
``gemini:<model>``) wrapped in the SQLite response cache, so a run can be replayed offline and
a read-only cache can prove that a result came from recorded replies only.
"""
