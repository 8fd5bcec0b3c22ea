"""Transcriptions of optimal-control problems into NLPs (CasADi Opti).

``scenarios.ScenarioShooting``: direct multiple shooting over one load profile (OL CCD) or
several sharing one design (the clairvoyant scenario bound).
"""

from ccd.transcription.scenarios import (
    ScenarioShooting,
    ScenarioSolution,
    TranscriptionSolution,
    one_scenario,
)

__all__ = ["ScenarioShooting", "ScenarioSolution", "TranscriptionSolution", "one_scenario"]
