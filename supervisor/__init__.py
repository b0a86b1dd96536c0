"""pneurob.supervisor"""
