"""The course's reference answers, one module per check module, each function named as the
exercise's stub in its notebook. A notebook whose exercise is not done (or wrong) goes on with
these; `fdp_lite.grade.fill_solutions` pastes them into a notebook's exercise cells (the tests
run every notebook that way once). Read them after trying: they are the answers.
"""
