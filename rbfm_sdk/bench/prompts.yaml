# rbfm-sdk bench's held-out prompt set (issue 15; paper §4 "Evaluation & Metrics").
#
# Held out: no text here (alone or inside a script) is verbatim one the planners are trained
# on — the synthetic corpus's texts (rbfm_sdk/training/actions.py), the expert-recorded
# corpus's (rbfm_sdk/training/expert_corpus.py) and the demo bundle's text table; they are
# paraphrases of the same behaviours, so the planner meets them through the text encoder
# (MiniLM), not its table. tests/test_bench_prompts.py checks it against every text those
# modules can generate.
#
# Episodes cycle through the kinds in turn (text 0, script 0, target 0, text 1, ...), so a
# short bench already has each kind:
#   texts:   one text command for the whole episode;
#   scripts: timed text commands, the syntax of `rbfm-sdk run --script`
#            ("SECONDS:text;SECONDS:text"; text only, no cmd_vel: the planner takes text);
#   targets: a target spec of rbfm_sdk/localization/targets.py (robot world: origin at the
#            initial footprint, x along the initial heading, z up, metres) with the text sent
#            with it; static and moving (circle, figure8...), within arm's reach and a walk
#            away. Scored with the runtime's reaching criterion (within 0.15 m by 5 s).
texts:
  - give a friendly wave with your right hand
  - stroll forward
  - lift both arms toward the sky
  - spin to your left on the spot
  - bow to the audience
  - take a few steps backwards
  - crouch down low
  - jab forward with your fists
scripts:
  - "0:stroll forward;4:come to a standstill;6:give a friendly wave with your right hand"
  - "0:crouch down low;3:stand up straight and stay put;5:lift both arms toward the sky"
  - "0:spin to your left on the spot;3:head straight ahead;6:wait there calmly"
  - "0:take a few steps backwards;3:bow to the audience;6:wave with your left hand"
targets:
  - {target: "static:x=0.3,y=-0.2,z=0.95", text: "touch the marker with your right hand"}
  - {target: "circle:radius=0.15,period=20,cx=0.3,z=0.95", text: "follow the moving marker with your hand"}
  - {target: "static:x=1.2,y=0.3,z=0.9", text: "walk up to the marker and touch it"}
  - {target: "circle:radius=1,period=20", text: "chase the marker and put a hand on it"}
