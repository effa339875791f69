# The paper's Appendix E, second ablation: one fully connected stack shared by the policy and the
# critic (0.90x minatar_cnn's parameters). The paper: "drastically reduces performance".
model:
  kind: minatar_shared_decoder
