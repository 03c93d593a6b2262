"""Steering: the loop that executes, clarifies or asks for help, and the users it talks to."""
