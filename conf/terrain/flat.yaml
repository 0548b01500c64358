# The nominal flat tiled floor (Fig. 11a): the plant is exactly the nominal model the planners and
# bottom controllers use (the paper's base model was identified here), so no terrain effect at all.
name: flat
nominal: true
