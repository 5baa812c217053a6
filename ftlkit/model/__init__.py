"""The paper's model: Dreamer v1's networks, the RSSM, the losses and the agent (floor 3, docs/architecture.md).

networks        the conv encoder and decoder, the MLP heads, the tanh-Normal actor (the plain layers)
rssm            the recurrent state-space model (the plain time loops)
losses          Dreamer v1's losses as small pure functions
initialisation  Dreamer v1's Keras initialisation
dreamer         `Dreamer`: the six named modules, their optimisers, the update and its three losses
fast            the speed path: drop-ins with the plain parameters, chosen where the model is built
reference       the straightforward update, to read beside the paper and to test the fast path against
"""
