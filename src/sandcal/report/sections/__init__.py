"""The sections of the report page, one module per stage: ``experiments``
(ingest), ``fit`` and ``calibration``, plus ``provenance``. Each section
function takes the stage's Dataset (``None`` where the stage has not run) and
returns :class:`~sandcal.report.kit.Section` objects."""
