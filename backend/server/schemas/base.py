"""The base of the response models and the number type they use."""

from __future__ import annotations

from typing import Annotated

from pydantic import BaseModel, ConfigDict, WithJsonSchema

__all__ = ["Answer", "Real", "MODEL_ROUTE"]

#: a JSON number: an int stays an int, a float a float (``float`` would turn 3 into 3.0)
Real = Annotated[int | float, WithJsonSchema({"type": "number"})]

#: route options for a model answer: keys the answer did not hold are not added
MODEL_ROUTE = {"response_model_exclude_unset": True}


class Answer(BaseModel):
    """A JSON object answered by a route; keys the model does not name pass through."""

    model_config = ConfigDict(extra="allow")
