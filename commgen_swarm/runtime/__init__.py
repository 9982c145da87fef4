"""The networked runtime's own modules, apart from the simulator and the policies they run.

* :mod:`.config` -- the run specification (what the launcher hands every process) and the radio's geometry;
* :mod:`.wire` -- every message's format, its byte limits and its validation;
* :mod:`.radio` -- the relay that carries the latent messages and applies the configured loss;
  :mod:`.radio_losses` -- where a run's messages went (heard, lost to the model, lost to overload);
* :mod:`.zenoh_config`, :mod:`.security`, :mod:`.tls` -- sessions, per-run credentials, access
  control and mutual TLS; :mod:`.multihost` -- agents on other hosts;
* :mod:`.priority`, :mod:`.foreign_threads`, :mod:`.cpu_cost` -- scheduling, cheap callbacks on
  Zenoh's threads, and where a run's CPU time goes.

The processes themselves live in :mod:`commgen_swarm.world` and :mod:`commgen_swarm.agents`.
"""
