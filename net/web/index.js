// The index page's form goes to /ROOM (a form cannot build a path by itself).
const form = document.getElementById('go');
form.addEventListener('submit', (event) => {
	event.preventDefault();
	const room = new FormData(form).get('room');
	if (/^[A-Za-z0-9_-]{1,32}$/.test(room)) location.href = '/' + room;
});
