"""pneurob.blackboard"""
