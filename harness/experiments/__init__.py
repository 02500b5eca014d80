"""The paper's experiments on the simulated world: the closed loop (:mod:`.closed_loop`), the
scenarios of ``virco simulate`` (:mod:`.scenarios`), stiffness extraction (:mod:`.stiffness`),
plots (:mod:`.plots`) and simulated identification records (:mod:`.simulated_records`)."""
