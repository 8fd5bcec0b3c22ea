"""Transcriptions of optimal-control problems into NLPs (CasADi Opti)."""

from ccd.transcription.multiple_shooting import MultipleShooting

__all__ = ["MultipleShooting"]
