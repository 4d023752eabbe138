# Close view: 20 cm x 20 cm, about 25 cm from the panel; 2 cm steps; 4992 grid starts.
scenario: close
