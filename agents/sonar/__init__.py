"""pneurob.agents.sonar"""
