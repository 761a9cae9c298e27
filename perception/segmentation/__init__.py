"""Saliency segmentation: loss, metrics, data, training, evaluation, inference.

Modules (each usable alone):

* :mod:`.losses`    -- hybrid BCE + SSIM + IoU loss with deep supervision (seed 000 §3.6)
* :mod:`.metrics`   -- MAE, F-, E-, S-measure (PySODMetrics conventions, numpy)
* :mod:`.data`      -- scene folders, image/mask folders, Labelme JSON; seed 000 §4.2 augmentation
* :mod:`.train`     -- :class:`~.train.Trainer` (checkpoints, resume, validation, plots)
* :mod:`.evaluate`  -- folder evaluation and PR / F-threshold plots
* :mod:`.inference` -- one full-size image -> probability map

Models live in :mod:`perception.models`; the shipped model is used by
:func:`perception.segment.predict_saliency`.
"""
