"""The teaching console: a person teaches the robot the elevator task in a web browser (``visnav teach
serve``). :mod:`visnav.console.session` wires the simulated building to the teaching engine and the
person's answers; :mod:`visnav.console.app` is the web application; :mod:`visnav.console.server` serves
it on loopback with an access token."""
