"""The benchmarks' goal lines say met or not met the right way round."""

from benchmarks import goals


def test_at_least_and_at_most_goals():
  speedup = goals.Goal("speed-up", 5.0, "x")
  share = goals.Goal("share", 10.0, "%", at_least=False)
  assert speedup.met(5.0) and speedup.met(7.1) and not speedup.met(4.99)
  assert share.met(10.0) and share.met(3.0) and not share.met(10.5)


def test_goal_line_names_value_goal_and_verdict():
  line = goals.goal_line(goals.PIPELINE_SHARE, 31.9, "preset cpu")
  assert line == (
      "issue 32 goal, pipeline share of the train step: 31.9 % "
      "(goal <= 10 %): NOT met; preset cpu"
  )
  line = goals.goal_line(goals.PERTURBATION_RATE, 17_250.4)
  assert line.endswith("17,250 /s (goal >= 16,000 /s): met")
