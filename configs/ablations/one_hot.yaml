# The paper's Appendix F: a one-hot game id concatenated onto the encoder's flattened output.
# The paper: "does not significantly impact online BYOT".
model:
  game_conditioning: true
