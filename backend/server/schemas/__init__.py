"""The JSON the routes answer with, as pydantic models (they document ``/docs`` and check answers).

Every model allows keys it does not name (they pass through, after the named ones) and the
routes leave out what the answer did not hold (``response_model_exclude_unset``), so a model
never changes an answer: same keys, same order, same values (:data:`base.Real` keeps an integer
an integer).
"""
