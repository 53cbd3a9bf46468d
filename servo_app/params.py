"""Base of every stage's parameter model, and the strict scalar types they use.

Each stage (estimator, law, mapping, smoother...) declares its parameters as a
subclass of :class:`StageParams` in its own module; the run configuration
(``servo_app.config``) is assembled from those models, so a YAML key and the
attribute the stage reads are one and the same. Values are SI (m, rad, s) unless
a key's name or description says otherwise (px, 0..255).

The scalars are strict: YAML ``"1.0"`` is not silently a float and ``1`` is not
``True``; an int is accepted where a float is expected.
"""

from __future__ import annotations

from typing import Annotated, TypeVar

from pydantic import BaseModel, ConfigDict, Field, Strict, model_validator

Float = Annotated[float, Strict()]
Int = Annotated[int, Strict()]
Bool = Annotated[bool, Strict()]


class StageParams(BaseModel):
    """Frozen, closed (unknown keys are errors), finite numbers only, defaults validated."""

    model_config = ConfigDict(
        extra="forbid", frozen=True, allow_inf_nan=False, populate_by_name=True, validate_default=True
    )


class DepthRangeParams(StageParams):
    """The depth an estimator uses: ``depth_min_m`` < z < ``depth_max_m`` (metres along the optical axis)."""

    depth_min_m: Float = Field(0.1, gt=0, le=10, description="nearest valid depth, m")
    depth_max_m: Float = Field(1.5, gt=0, le=10, description="farthest valid depth, m")

    @model_validator(mode="after")
    def _depth_range(self) -> DepthRangeParams:
        if self.depth_max_m <= self.depth_min_m:
            raise ValueError(
                f"got depth_max_m = {self.depth_max_m} <= depth_min_m = {self.depth_min_m}; "
                "expected a depth range with depth_max_m > depth_min_m"
            )
        return self


P = TypeVar("P", bound=BaseModel)


def expect(params: BaseModel, model: type[P], owner: str) -> P:
    """``params`` as the ``model`` that ``owner`` takes (a stage built with another's section is a bug)."""
    if not isinstance(params, model):
        raise TypeError(f"{owner} takes {model.__name__}, got {type(params).__name__}")
    return params
