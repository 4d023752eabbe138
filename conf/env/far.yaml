# Far view: 40 cm x 40 cm, about 50 cm from the panel; 4 cm steps; 3672 grid starts.
scenario: far
