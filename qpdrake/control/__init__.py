"""The ground-side controllers and the loop they close: the thrust-vector-to-attitude map,
the followers' PAC + CAC, the leader's pilot model, and the assembly of the loop. Gains are
inputs here; design/ chooses them. Imports only model/."""
