"""The communication-conditioned flow-matching policy of the paper's Section III.

* :mod:`.communication` -- message encoder M, interaction encoder I, compatibility alpha,
  ``aggregate_messages``;
* :mod:`.flow` -- linear path, tau embedding, velocity field u, the warm start's alpha;
* :mod:`.fast` -- the NumPy network copied from the modules, and the receding-horizon step every
  form of the policy runs (Euler from noise, warm start, guidance);
* :mod:`.arrays` -- the primitives that let the input and output transforms run on NumPy arrays,
  torch tensors and plain floats alike;
* :mod:`.teacher` -- privileged transformer T and decoder D;
* :mod:`.losses` -- L_CFM, L_UFM, L_intent, L_aux, L_total;
* :mod:`.policy` -- :class:`SwarmPolicy`, the inference API.
"""

from commgen_swarm.model.config import InferenceConfig, ModelConfig
from commgen_swarm.model.network import CommGenModel
from commgen_swarm.model.policy import AgentController, SwarmPolicy

__all__ = ["AgentController", "CommGenModel", "InferenceConfig", "ModelConfig", "SwarmPolicy"]
