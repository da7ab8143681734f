"""OptiGuide: optically guided real-time control of a 7-axis amtec r7 arm, after
A. Krasnych, "Optisch geführtes Steuerungskonzept eines Roboters in Echtzeit" (2004)."""
