"""The stages of the learning loop, one module each (data flows down the list):

* :mod:`.splits` — validation splits and the model-selection subsample;
* :mod:`.step1` — step 1, ``u_ns`` by eq. (6) with its model selection;
* :mod:`.residuals` — the per-point residuals of eq. (6) and of a row (eq. 8/10/12);
* :mod:`.rows` — one row: the row problem, the row models, the one row fit;
* :mod:`.rank` — rows added while eq. (10) falls (§III-C), refits and polish;
* :mod:`.selection` — the row model and ridge per problem by held-out eq. (10);
* :mod:`.refine` — the joint closed-form refit of constant constraints by eq. (10);
* :mod:`.parallel` — a batch split over threads, and the parts joined;
* :mod:`.record` — what a fit reports (:class:`~.record.Recorder`, :class:`~.record.TrainInfo`).

:class:`~torch_constraints.Trainer` runs them in order.
"""
