site_name: needlesteer
site_description: Plan and simulate bevel-tip flexible needle insertion into deforming soft tissue
docs_dir: docs
nav:
  - Home: index.md
  - "Outputs a robot can trust": outputs.md
  - "The tissue model (needlesteer simulate)": tissue-model.md
  - "Executing a plan in a world that differs": worlds.md
  - "Closed loop (needlesteer closed-loop)": closed-loop.md
  - "The paper's experiment, reproduced": reproduction.md
  - "Calibrating to your phantom": calibration.md
  - "The Python API": api.md
  - "The scenario file": scenario-file.md
  - "The plan file (plan.json, format_version 2)": plan-file.md
  - "How the planner works": planner.md
