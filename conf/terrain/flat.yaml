# The nominal flat tiled floor (Fig. 11a): the plant is exactly the nominal model, no terrain effect.
name: flat
