"""Using a trained agent: where it comes from (a run folder, a checkpoint, an export),
:class:`Policy`, evaluating it (:mod:`.evaluate`), videos of its episodes, exports and
their model card. Above :mod:`ctoprl.training`, which imports none of it."""
